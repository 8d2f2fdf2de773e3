"""Every Python block of README.md runs as written, from an empty folder, twice in a row."""
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"^```python\n(.*?)^```", (ROOT / "README.md").read_text(), flags=re.S | re.M)


def test_readme_has_python_blocks():
    assert BLOCKS, "README.md has no ```python block"


@pytest.mark.parametrize("code", BLOCKS, ids=[f"block{i}" for i in range(len(BLOCKS))])
def test_readme_block_runs_twice(code, tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
        p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    for attempt in (1, 2):                      # a second run in the same folder: nothing may be left in the way
        folder = tmp_path / "run"
        folder.mkdir(exist_ok=True)
        if attempt == 1:
            assert not any(folder.iterdir())
        proc = subprocess.run([sys.executable, "-c", code], cwd=folder, env=env, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, f"run {attempt} failed:\n{proc.stderr[-3000:]}"
        assert proc.stdout.strip(), f"run {attempt} printed nothing"


def test_readme_setup_commands_are_what_ci_runs():
    """The README's install and test commands are the ones .ci/run runs (comments aside)."""
    first_bash = re.search(r"^```bash\n(.*?)^```", (ROOT / "README.md").read_text(), flags=re.S | re.M).group(1)
    readme = [line.split("#")[0].strip() for line in first_bash.splitlines() if line.strip()]
    ci = {line.split("#")[0].strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()}
    assert len(readme) == 3, readme
    install, _main_job, tests = readme
    assert install in ci, f"README install command {install!r} is not in .ci/run"
    assert tests in ci, f"README test command {tests!r} is not in .ci/run"


def test_readme_cites_no_path_outside_the_repository():
    """A person who clones the repository has no ../shared folder: the README cites none."""
    text = (ROOT / "README.md").read_text()
    assert "../" not in text, "README.md refers to a path outside the repository"
