"""Location of the package's data folder (shared helper)."""
from __future__ import annotations

from pathlib import Path


def data_dir() -> Path:
    """Return the project's ``data/`` folder.

    Installed-wheel layout first (``tailsitter_opt/data``), else the source checkout /
    editable install layout (``<repo>/data`` next to the package directory).
    """
    here = Path(__file__).parent / "data"
    if here.exists():
        return here
    return Path(__file__).resolve().parents[1] / "data"
