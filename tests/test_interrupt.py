"""Ctrl-C: every command family stops within seconds of SIGINT, exits 130 with one line on stderr
(no traceback), and leaves no output file, not even a temporary one.

Each test starts the command in a subprocess, waits until it is working (its progress bar has
appeared, or a transition's IPOPT solve has started), sends SIGINT and measures the time to exit.
IPOPT (through CasADi) catches SIGINT itself and ends the solve with a failed status: the trim,
transition and sweep cases check that this still stops the command instead of going on."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: seconds from SIGINT to the exit that the tests accept (the target is under a second; a busy
#: shared machine can stretch one step of a rollout)
EXIT_BOUND_S = 5.0

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def _cpu_s(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


#: the command line, with a line on stderr when an IPOPT solve of a transition starts (so that the
#: interrupt is sent while IPOPT runs, the case where CasADi swallows it)
IN_IPOPT = "IPOPT-SOLVE-STARTS"
_PROGRAM = f"""
import sys
from tailsitter_opt.transition import problem
_solve = problem.TransitionNLP.solve
def solve(self, z0):
    print("{IN_IPOPT}", file=sys.stderr, flush=True)
    return _solve(self, z0)
problem.TransitionNLP.solve = solve
from tailsitter_opt.cli import main
sys.exit(main())
"""


def interrupt(argv, tmp_path, *, working_cpu_s=3.0, marker=None, settle=0.5, start_timeout=240.0):
    """Run ``tailsitter-opt argv``, SIGINT it once it works (its CPU time past ``working_cpu_s``,
    or ``marker`` on its stderr, then ``settle`` seconds); -> (exit code, seconds to exit, stderr)."""
    err_path = tmp_path / "stderr.txt"
    env = dict(os.environ, PYTHONPATH=str(ROOT), TAILSITTER_OPT_COMPILE=os.environ.get("TAILSITTER_OPT_COMPILE",
                                                                                        "never"))
    with err_path.open("w") as err:
        p = subprocess.Popen([sys.executable, "-c", _PROGRAM, *map(str, argv)], cwd=tmp_path,
                             stdout=subprocess.DEVNULL, stderr=err, env=env)
    try:
        t_start = time.monotonic()
        while True:
            assert p.poll() is None, f"finished before the interrupt: {err_path.read_text()[-400:]}"
            if marker is not None and marker in err_path.read_text():
                break
            if marker is None and _cpu_s(p.pid) >= working_cpu_s:
                break
            assert time.monotonic() - t_start < start_timeout, "never started working"
            time.sleep(0.1)
        time.sleep(settle)
        p.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        try:
            code = p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            code = None
        return code, time.monotonic() - t0, err_path.read_text()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def check(code, dt, err, tmp_path, command):
    assert code == 130, err[-600:]
    assert dt < EXIT_BOUND_S, f"{dt:.1f} s to stop"
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip()]
    assert lines[-1] == f"tailsitter-opt {command}: interrupted"
    assert sum("interrupted" in ln for ln in lines) == 1 and "Traceback" not in err and "error:" not in err
    assert "NonIpopt_Exception_Thrown" not in err and "User_Requested_Stop" not in err
    left = sorted(p.name for p in tmp_path.rglob("*") if p.name not in ("stderr.txt", "log.csv", "log.json"))
    assert left == [], f"left behind: {left}"


def test_trim_sweep_stops(tmp_path):
    code, dt, err = interrupt(["trim", "--pitch", "0:90:0.01", "--allow-large", "--out", "out/trim.csv"], tmp_path,
                              marker="pt/s")
    check(code, dt, err, tmp_path, "trim")


def test_transition_stops(tmp_path):
    code, dt, err = interrupt(["transition", "--log", "tr.csv", "--plot", "tr.png"], tmp_path, marker=IN_IPOPT,
                              settle=0.2)
    check(code, dt, err, tmp_path, "transition")


def test_simulate_stops(tmp_path):
    """(A guard: simulate stopped on Ctrl-C before this change too.)"""
    code, dt, err = interrupt(["simulate", "--duration", "300", "--jit", "no", "--out", "sim.csv"], tmp_path,
                              marker="chunk")
    check(code, dt, err, tmp_path, "simulate")


def test_montecarlo_in_process_stops(tmp_path):
    code, dt, err = interrupt(["montecarlo", "--scenario", "hover", "--runs", "64", "--jit", "no", "--out", "mc.csv",
                               "--report", "rep"], tmp_path, marker="run/s")
    check(code, dt, err, tmp_path, "montecarlo")


def test_sweep_of_transitions_stops(tmp_path):
    code, dt, err = interrupt(["sweep", "--job", "transition", "--param", "body.mass=1.3,1.4,1.5,1.6,1.7",
                               "--out", "sw.csv"], tmp_path, marker=IN_IPOPT, settle=0.2)
    check(code, dt, err, tmp_path, "sweep")


@pytest.fixture
def flight_log(tmp_path):
    import tailsitter_opt as tso
    tso.simulate(tso.load_vehicle(), "fig11", duration=2.0, jit=False, log_path=tmp_path / "log.csv")
    return tmp_path / "log.csv"


def test_diagnose_stops(tmp_path, flight_log):
    """(A guard: diagnose stopped on Ctrl-C before this change too.)"""
    code, dt, err = interrupt(["diagnose", flight_log, "--report", "rep", "--write-fitted", "fit.toml"], tmp_path,
                              marker="candidates:", settle=0.3)
    check(code, dt, err, tmp_path, "diagnose")
