"""Benchmark: reading a large flight log.

Prints one JSON object: time and peak memory (max RSS of a fresh process, minus that process's
current RSS just before reading, Linux) of ``read_log`` on a generated flight log of about ``--mb`` MB (default 200),
against the baseline the package used before (all lines read into Python strings, then
``numpy.genfromtxt``), measured in the same run on the same file.

    python benchmarks/bench_read_log.py [--mb 200]
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = r"""
import resource, sys, time, json
import numpy as np
import tailsitter_opt.io.flightlog as fl
path, which = sys.argv[1], sys.argv[2]
def rss_kb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
rss0 = rss_kb()          # resident set before reading (after the imports)
t0 = time.perf_counter()
if which == "read_log":
    n = len(fl.read_log(path))
else:   # the previous reader: every line as a Python string, then genfromtxt
    with open(path) as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    data = np.genfromtxt(lines[1:], delimiter=",", dtype=float)
    n = data.shape[0]
wall = time.perf_counter() - t0
rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"rows": n, "wall_s": wall, "peak_rss_mb": rss1 / 1024, "extra_rss_mb": (rss1 - rss0) / 1024}))
"""


def make_log(path: Path, mb: float) -> int:
    """A valid flight log of about ``mb`` MB (hovering attitude, a steady climb, sensor noise):
    written in blocks with numpy, never held whole."""
    from tailsitter_opt.io.flightlog import required_columns
    names = required_columns(4) + ["battery_voltage", "airspeed"]
    rng = np.random.default_rng(0)
    rows, block = 0, 100_000
    with path.open("w") as fh:
        fh.write(",".join(names) + "\n")
        while path.stat().st_size < mb * 1e6 if rows else True:
            n = block
            t = (rows + np.arange(n)) * 0.01
            cols = {c: 0.005 * rng.normal(0, 1, n) for c in names}        # rates, and the rest: small noise
            cols["t"] = t
            cols["q_w"], cols["q_x"], cols["q_y"], cols["q_z"] = np.ones(n), np.zeros(n), np.zeros(n), np.zeros(n)
            for a, v in zip("ned", (1.0, 0.5, -0.2)):          # a steady climb: position the integral of velocity
                cols[f"v_{a}"] = v + 0.02 * rng.normal(0, 1, n)
                cols[f"p_{a}"] = v * t + 0.02 * rng.normal(0, 1, n)
            cols["battery_voltage"] = 16.0 + 0.05 * rng.normal(0, 1, n)
            cols["airspeed"] = 1.1 + 0.1 * rng.normal(0, 1, n)
            for i in range(1, 5):
                cols[f"sigma_{i}"] = 600 + rng.normal(0, 3, n)
                cols[f"pwm_{i}"] = rng.uniform(0.4, 0.6, n)
            np.savetxt(fh, np.column_stack([cols[c] for c in names]), delimiter=",", fmt="%.9g")
            fh.flush()
            rows += n
    return rows


def run(path, which):
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), which], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{which} failed: {out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=float, default=200.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "big.csv"
        t0 = time.perf_counter()
        rows = make_log(p, args.mb)
        size_mb = p.stat().st_size / 1e6
        gen_s = time.perf_counter() - t0
        new = run(p, "read_log")
        old = run(p, "genfromtxt_lines")
    print(json.dumps({"file_mb": round(size_mb, 1), "rows": rows, "generate_s": round(gen_s, 1),
                      "read_log": new, "baseline_lines_genfromtxt": old,
                      "speedup": round(old["wall_s"] / new["wall_s"], 2),
                      "extra_memory_per_file_size": {"read_log": round(new["extra_rss_mb"] / size_mb, 2),
                                                     "baseline": round(old["extra_rss_mb"] / size_mb, 2)}}))


if __name__ == "__main__":
    main()
