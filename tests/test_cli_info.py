import json
import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "tailsitter_opt", *args], capture_output=True, text=True)


def test_help_lists_commands():
    r = run("--help")
    assert r.returncode == 0 and "info" in r.stdout


def test_info_json():
    r = run("info", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["mass_kg"] == 1.5 and len(d["states"]) == 17


def test_bad_vehicle_file_is_one_line_error(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text("[body]\n")
    r = run("info", "--vehicle", str(p))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "error" in r.stderr
