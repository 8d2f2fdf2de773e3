"""`tailsitter-opt trim` and `tailsitter-opt linearize` from the command line."""
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # as the console script does (``python -m tailsitter_opt.cli`` would make a second copy of the
    # cli module as __main__, whose UsageError is another class)
    code = "import sys; from tailsitter_opt.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=120)


def test_trim_json_and_files(tmp_path):
    out, png = tmp_path / "trim.csv", tmp_path / "trim.png"
    r = run("trim", "--pitch", "0:90:10", "--json", "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    pts = d["points"]
    assert [p["pitch_deg"] for p in pts] == [0, 10, 20, 30, 40, 50, 60, 70, 80, 90]
    for key in ("pitch_deg", "airspeed_mps", "thrust_total_N", "pwm", "rpm", "aoa_deg", "feasible", "status"):
        assert key in pts[0]
    assert len(pts[-1]["pwm"]) == 4 and len(pts[-1]["rpm"]) == 4
    assert pts[0]["feasible"] is False and pts[0]["airspeed_mps"] is None and pts[0]["reason"]
    assert pts[-1]["feasible"] is True and abs(pts[-1]["airspeed_mps"]) < 1e-6
    assert isinstance(d["solve_s"], float)
    assert out.exists() and png.exists() and png.stat().st_size > 1000
    # refuses to overwrite without --force
    r2 = run("trim", "--pitch", "90", "--out", str(out))
    assert r2.returncode == 2 and "exists" in r2.stderr and r2.stderr.strip().count("\n") == 0
    r3 = run("trim", "--pitch", "90", "--out", str(out), "--force")
    assert r3.returncode == 0, r3.stderr


def test_trim_bad_argument_is_one_line_error():
    for args in (["--pitch", "a:b"], ["--pitch", "500"], ["--wind", "1,2"]):
        r = run("trim", *args)
        assert r.returncode == 2, args
        assert r.stderr.strip().count("\n") == 0 and "error" in r.stderr


def test_linearize_json():
    r = run("linearize", "--pitch", "12", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["states"][6:9] == ["dtheta_x", "dtheta_y", "dtheta_z"] and len(d["states"]) == 16
    assert d["inputs"] == ["pwm_1", "pwm_2", "pwm_3", "pwm_4"]
    assert len(d["eigenvalues"]) == 16 and all(len(e) == 2 for e in d["eigenvalues"])
    assert len(d["modes"]) == 16 and "name" in d["modes"][0]


def test_linearize_infeasible_and_bad_argument():
    r = run("linearize", "--pitch", "0", "--json")
    assert r.returncode == 1
    assert json.loads(r.stdout)["feasible"] is False
    r = run("linearize", "--pitch", "x")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0


def test_trim_at_airspeeds_and_the_exit_rule():
    """One exit rule for trim and linearize: 0 if any requested point trims, 1 if none, 2 bad input."""
    r = run("trim", "--airspeed", "10:25:5", "--json")
    assert r.returncode == 0, r.stderr
    pts = json.loads(r.stdout)["points"]
    assert [p["airspeed_cmd_mps"] for p in pts] == [10, 15, 20, 25]
    assert all(p["feasible"] and abs(p["airspeed_mps"] - p["airspeed_cmd_mps"]) < 1e-9 for p in pts)
    assert all(a["pitch_deg"] > b["pitch_deg"] for a, b in zip(pts, pts[1:]))
    r = run("trim", "--pitch", "0", "--json")                # infeasible only: exit 1, with its reason
    assert r.returncode == 1 and json.loads(r.stdout)["points"][0]["reason"]
    r = run("trim", "--pitch", "0,45", "--json")             # one feasible point: exit 0
    assert r.returncode == 0 and json.loads(r.stdout)["n_feasible"] == 1
    r = run("linearize", "--pitch", "0,45", "--json")
    assert r.returncode == 0 and [p["feasible"] for p in json.loads(r.stdout)["points"]] == [False, True]
    r = run("trim", "--pitch", "12", "--airspeed", "15")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert "exit status" in run("trim", "--help").stdout and "exit status" in run("linearize", "--help").stdout


def test_linearize_a_turn_in_the_turning_frame():
    r = run("linearize", "--pitch", "20", "--turn-rate", "20", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["frame"] == "turning" and len(d["states"]) == 16
    assert d["stability"].startswith(("marginally stable", "unstable", "asymptotically"))
