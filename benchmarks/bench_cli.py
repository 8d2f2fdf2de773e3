"""Benchmark: end-to-end wall time of the command line (issue 13's table), warm and cold cache.

Prints one JSON object.  Each command is run as a user runs it (a fresh ``python`` process through
the console entry point) and timed from the outside: wall time and the CPU time of the process
(user + system, from ``resource.getrusage``).  The CPU time is the better figure on a busy
machine, where the wall time also counts the waits for a core.

* warm: the disk cache (``TAILSITTER_OPT_CACHE``) filled by earlier runs of the same command
  (``simulate`` once with ``--jit yes``, after which the default ``--jit auto`` finds the compiled
  rollout); the median of ``--repeat`` runs.
* cold: an empty cache folder; ``simulate`` as the default run (interpreted rollout, model built)
  and with ``--jit yes`` (builds and compiles the rollout with gcc).
* baseline: the same warm runs on the code a user would otherwise run, the source tree of
  ``--baseline REV`` (default: the 0.1 layout of commit 63e9e5d), unpacked with ``git archive``.

Usage: python benchmarks/bench_cli.py [--repeat N] [--baseline REV] [--no-baseline] [--only NAME,...]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (command-line arguments, target wall time on a warm cache [s])
COMMANDS = {
    "info": (["info", "--json"], 0.5),
    "trim": (["trim", "--pitch", "0:90:1", "--json", "--no-progress"], 1.0),
    "linearize": (["linearize", "--pitch", "12", "--json"], 1.0),
    "simulate": (["simulate", "--scenario", "fig11", "--json"], 1.5),
    "transition_collocation": (["transition", "--to-pitch", "12", "--method", "collocation", "--json"], 3.0),
    "transition_shooting": (["transition", "--to-pitch", "12", "--method", "shooting", "--json"], 3.0),
}
COLD_TARGET_SIMULATE = 30.0

_CODE = "import sys; from tailsitter_opt.cli import main; sys.exit(main(sys.argv[1:]))"


def run(args, source: Path, cache: Path, timeout=900) -> dict:
    """One command in a fresh process: exit code, wall [s], CPU [s]."""
    env = dict(os.environ, PYTHONPATH=str(source), TAILSITTER_OPT_CACHE=str(cache))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _CODE, *args], cwd=tempfile.gettempdir(), env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    out = {"exit": r.returncode, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3)}
    if r.returncode != 0:
        out["stderr"] = r.stderr.strip().splitlines()[-1:] if r.stderr.strip() else []
    return out


def median_of(args, source, cache, repeat) -> dict:
    runs = [run(args, source, cache) for _ in range(repeat)]
    return {"wall_s": statistics.median(r["wall_s"] for r in runs),
            "cpu_s": statistics.median(r["cpu_s"] for r in runs),
            "exit": max(r["exit"] for r in runs), "runs": len(runs)}


def warm(names, source, cache, repeat) -> dict:
    res = {}
    for name in names:
        args, _ = COMMANDS[name]
        if name == "simulate":
            run(args + ["--jit", "yes"], source, cache)  # compile once: later runs find the library
        else:
            run(args, source, cache)
        res[name] = median_of(args, source, cache, repeat)
    return res


def unpack(rev: str, into: Path) -> Path | None:
    """The source tree of ``rev`` (package and data), or None if git cannot give it."""
    try:
        arc = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "tailsitter_opt", "data"],
                             capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    into.mkdir(parents=True, exist_ok=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=arc, check=True)
    return into


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline", default="63e9e5d")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--only", default=None, help="comma-separated subset of " + ",".join(COMMANDS))
    args = ap.parse_args(argv)
    names = list(COMMANDS) if not args.only else [n for n in args.only.split(",") if n in COMMANDS]
    out = {"machine": {"cpus": os.cpu_count(), "load_avg_1min_start": round(os.getloadavg()[0], 2)},
           "targets_warm_s": {n: COMMANDS[n][1] for n in names}, "target_cold_simulate_s": COLD_TARGET_SIMULATE}
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        if "simulate" in names:
            out["cold"] = {"simulate": run(COMMANDS["simulate"][0], ROOT, td / "cold1"),
                           "simulate_jit_yes": run(COMMANDS["simulate"][0] + ["--jit", "yes"], ROOT, td / "cold2")}
        if "info" in names:
            out.setdefault("cold", {})["info"] = run(COMMANDS["info"][0], ROOT, td / "cold3")
        out["warm"] = warm(names, ROOT, td / "warm", args.repeat)
        out["warm_meets_target"] = {n: out["warm"][n]["wall_s"] <= COMMANDS[n][1] for n in names}
        out["warm_cpu_meets_target"] = {n: out["warm"][n]["cpu_s"] <= COMMANDS[n][1] for n in names}
        if not args.no_baseline:
            src = unpack(args.baseline, td / "baseline_src")
            if src is not None:
                out["baseline"] = {"rev": args.baseline, **warm(names, src, td / "baseline_cache", args.repeat)}
                out["speedup_cpu_vs_baseline"] = {
                    n: round(out["baseline"][n]["cpu_s"] / out["warm"][n]["cpu_s"], 2) for n in names
                    if out["warm"][n]["cpu_s"] > 0}
    out["machine"]["load_avg_1min_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
