"""Reading the model's data tables: CSV with ``#`` comment lines and a header line.

Propeller tables (``data/propellers``) and airframe tables (``data/aero``) share this form; one
reader parses it and names what is wrong (file, column, data row and line).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["CommentedTable", "read_commented_csv"]


@dataclass(frozen=True)
class CommentedTable:
    """A parsed table file.

    Parameters
    ----------
    path : Path
        The file.
    comments : tuple of (int, str)
        ``(line number, text after '#')`` of every comment line, in order.
    header : tuple of str
        Column names.
    columns : dict
        Required column name -> float array, one entry per data row.
    lines : ndarray of int
        File line number of each data row.
    """

    path: Path
    comments: tuple
    header: tuple
    columns: dict
    lines: np.ndarray


def _split(path):
    comments, header, rows = [], None, []
    with open(path, encoding="utf-8") as fh:
        for lineno, raw in enumerate(fh, 1):
            line = raw.strip()
            if not line:
                continue
            if line.startswith("#"):
                comments.append((lineno, raw.rstrip("\n")[raw.index("#") + 1:]))
            elif header is None:
                header = tuple(c.strip() for c in line.split(","))
            else:
                rows.append((lineno, [c.strip() for c in line.split(",")]))
    return comments, header, rows


def _number(path, name, r, lineno, text):
    try:
        v = float(text) if text != "" else math.nan
    except ValueError:
        raise ValueError(f"{path}: column {name!r}, data row {r + 1} (line {lineno}): not a number: {text!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{path}: column {name!r}, data row {r + 1} (line {lineno}): NaN/missing value")
    return v


def read_commented_csv(path, required, kind: str = "table", strict_width: bool = False) -> CommentedTable:
    """Parse a commented CSV table and check its required columns.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    required : sequence of str
        Columns that must be present (extra columns are ignored).
    kind : str
        What the file is, for messages ("propeller table", ...).
    strict_width : bool
        Refuse data rows with a different number of fields than the header.

    Returns
    -------
    CommentedTable

    Raises
    ------
    ValueError
        No header, a missing column, no data rows, a row of the wrong width, a non-numeric or
        non-finite value: the message names the file, the column and the line.
    """
    path = Path(path)
    comments, header, rows = _split(path)
    if header is None:
        raise ValueError(f"{path}: {kind} has no header line")
    missing = [c for c in required if c not in header]
    if missing:
        # the header is not echoed: the path may point at any file, whose contents stay private
        raise ValueError(f"{path}: missing column(s) {', '.join(repr(c) for c in missing)} "
                         f"(its header has {len(header)} other column(s); is it a {kind}?)")
    if not rows:
        raise ValueError(f"{path}: {kind} has no data rows")
    if strict_width:
        for lineno, cells in rows:
            if len(cells) != len(header):
                raise ValueError(f"{path}:{lineno}: expected {len(header)} values, got {len(cells)}")
    cols = {}
    for name in required:
        k = header.index(name)
        cols[name] = np.array([_number(path, name, r, lineno, cells[k] if k < len(cells) else "")
                               for r, (lineno, cells) in enumerate(rows)])
    return CommentedTable(path, tuple(comments), header, cols, np.array([ln for ln, _ in rows]))
