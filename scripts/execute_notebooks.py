"""Execute the notebooks in place, so that the repository and the documentation show their outputs.

Usage: ``python scripts/execute_notebooks.py [NOTEBOOK ...]`` (default: every ``notebooks/*.ipynb``).

Each notebook runs top to bottom in a fresh kernel with the inline backend and its figures at 80 dpi
(to keep the committed files small); files a notebook writes go to a temporary folder
(``TSO_NOTEBOOK_OUT``), as in ``tests/test_notebooks.py``. The documentation build never executes
the notebooks: it renders the outputs committed here.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import nbclient
import nbformat

NB_DIR = Path(__file__).resolve().parents[1] / "notebooks"


def execute(path: Path) -> float:
    """Run one notebook in place; return its wall time [s]."""
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as out:
        os.environ["TSO_NOTEBOOK_OUT"] = out
        os.environ.pop("MPLBACKEND", None)        # the inline backend, so that figures are outputs
        client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                         extra_arguments=["--InlineBackend.rc={'figure.dpi': 80}"],
                                         resources={"metadata": {"path": str(NB_DIR)}})
        client.execute()
    for cell in nb.cells:
        cell.metadata.pop("execution", None)
    nbformat.write(nb, path)
    return time.perf_counter() - t0


def main(argv: list[str]) -> int:
    paths = [Path(a) for a in argv] or sorted(NB_DIR.glob("*.ipynb"))
    for p in paths:
        dt = execute(p)
        print(f"{p.name}: {dt:.1f} s, {p.stat().st_size / 1e3:.0f} kB", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
