"""MATLAB ``.mat`` logs (through scipy): a struct of equal-length numeric fields as columns.

The TU Delft MAVLab wind-tunnel run (``../shared/data/real/tudelft_wind_tunnel/wt.mat``; Ntouros,
Kelley & Smeur 2025, arXiv 2507.03456, CC-BY-4.0) is a struct ``data`` with fields ``airspeed``
[m/s], ``rpm`` [1/min], ``voltage`` [V], ``current`` [A] (DC supply current), ``t`` [s] and the
sample rate ``fs`` [Hz]; :func:`read_mat_struct` returns such a struct's fields as arrays.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["read_mat_struct"]


def read_mat_struct(path, struct: str | None = None) -> tuple[dict, dict]:
    """The numeric fields of a struct in a MATLAB file.

    Parameters
    ----------
    path : str or Path
        A ``.mat`` file (MATLAB 5 to 7.2; scipy.io.loadmat).
    struct : str, optional
        The variable holding the struct (default: the only struct variable, else ``data``).

    Returns
    -------
    columns : dict of str to ndarray
        The struct's fields with as many entries as the longest field (1-D float arrays).
    scalars : dict of str to float
        Its one-element fields (e.g. ``fs``).

    Raises
    ------
    ValueError
        Naming the file: not a MATLAB file, no such struct, or no column field.
    """
    from scipy.io import loadmat
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"MATLAB log not found: {path}")
    try:
        m = loadmat(path, squeeze_me=True, struct_as_record=False)
    except (ValueError, TypeError, OSError, NotImplementedError) as e:
        raise ValueError(f"{path}: not a readable MATLAB file ({e})") from None
    structs = {k: v for k, v in m.items() if not k.startswith("__") and hasattr(v, "_fieldnames")}
    if struct is None:
        struct = next(iter(structs)) if len(structs) == 1 else "data"
    if struct not in structs:
        raise ValueError(f"{path}: no struct variable {struct!r}; structs: {sorted(structs)}")
    s = structs[struct]
    fields = {}
    for f in s._fieldnames:
        v = np.atleast_1d(np.asarray(getattr(s, f)))
        if v.dtype.kind in "fiub":
            fields[f] = v.astype(float).ravel()
    if not fields:
        raise ValueError(f"{path}: struct {struct!r} has no numeric field")
    n = max(v.size for v in fields.values())
    cols = {k: v for k, v in fields.items() if v.size == n and n > 1}
    scalars = {k: float(v[0]) for k, v in fields.items() if v.size == 1}
    if not cols:
        raise ValueError(f"{path}: struct {struct!r} has no column field (all fields are scalars)")
    return cols, scalars
