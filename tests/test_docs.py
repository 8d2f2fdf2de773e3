"""The documentation builds with warnings as errors (the README's command, into a temporary folder).

The notebooks are rendered from the outputs committed in notebooks/ and not executed here
(tests/test_notebooks.py executes them).
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("sphinx", reason="documentation tools not installed (pip install -e '.[docs]')")
pytest.importorskip("myst_nb", reason="documentation tools not installed (pip install -e '.[docs]')")
pytest.importorskip("numpydoc", reason="documentation tools not installed (pip install -e '.[docs]')")


@pytest.mark.slow
def test_docs_build_without_warnings(tmp_path):
    out = tmp_path / "html"
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-b", "html", "-q",
                           "-d", str(tmp_path / "doctrees"), str(ROOT / "docs"), str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-5000:]
    pages = {p.relative_to(out).as_posix() for p in out.rglob("*.html")}
    for page in ("index.html", "api/index.html", "guide/model.html", "guide/campaigns.html",
                 "notebooks/02_closed_loop.html", "changelog.html"):
        assert page in pages, f"{page} not built"
    # the notebooks are rendered with their committed outputs: their figures are in the page
    assert "<img" in (out / "notebooks" / "02_closed_loop.html").read_text()
