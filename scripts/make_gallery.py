"""Draw the documentation's gallery: one figure per capability, into ``docs/_static/gallery``.

Usage: ``python scripts/make_gallery.py [NAME ...]`` (default: every figure; names below). The
figures are committed; the documentation build does not run this script. Each one is drawn by a
result's own ``plot()`` on the built-in default vehicle, so a figure shows what a user gets.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tailsitter_opt as tso  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "_static" / "gallery"
DPI = 90


def _save(fig, name):
    OUT.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT / f"{name}.png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)


def _fig(ax_or_fig):
    return ax_or_fig if isinstance(ax_or_fig, plt.Figure) else np.ravel(ax_or_fig)[0].figure


def trim():
    """The level-flight trim curve, 0..90 deg of pitch (the paper's Fig. 12)."""
    curve = tso.trim_curve(tso.load_vehicle(), pitch_deg=np.arange(0.0, 91.0, 1.0))
    _save(_fig(curve.plot()), "trim")


def stability():
    """Eigenvalues of the linearised model at 12 deg of pitch, named by mode."""
    veh = tso.load_vehicle()
    sys12 = tso.linearize(veh, tso.trim(veh, 12.0), position=False)
    _save(_fig(tso.modal_analysis(sys12).plot()), "stability")


def closed_loop():
    """The paper's Fig. 11 flown in closed loop: hover to 10 deg with altitude hold."""
    _save(_fig(tso.simulate(tso.load_vehicle(), "fig11", duration=12.0).plot()), "closed_loop")


def transition():
    """A minimum-time hover-to-12-deg transition by direct collocation."""
    tr = tso.optimize_transition(tso.load_vehicle(), "hover", 12.0, "min-time", N=40, altitude_band=0.5)
    _save(_fig(tr.plot()), "transition")


def campaign():
    """A small Monte Carlo campaign of the robust controller: altitude-error histogram."""
    mc = tso.montecarlo(tso.load_vehicle(), "cruise", runs=16, turbulence="moderate", wind_max=5.0,
                        perturb="default", controller="robust", seed=0)
    _save(_fig(mc.plot()), "campaign")


def diagnosis():
    """A flight with a hidden CG offset, diagnosed: the gap by channel before and after the fit."""
    from tailsitter_opt.model.effects_library import CGOffset

    veh = tso.load_vehicle()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "cg.csv"
        tso.simulate(veh, "fig11", effects=[CGOffset(dx=0.01, dz=0.012)], log_path=path)
        res = tso.diagnose(tso.read_log(path), veh, ["cg_offset", "rotor_scale", "aero_scale"], rollouts=False)
    _save(_fig(res.plot()), "diagnosis")


def airframe():
    """An airframe table built from a geometry file (reflexed MH 45 wing)."""
    from tailsitter_opt._paths import data_dir

    air = tso.build_airframe(data_dir() / "geometry" / "zhang2017_reflexed.toml")
    _save(_fig(air.plot()), "airframe")


FIGURES = {f.__name__: f for f in (trim, stability, closed_loop, transition, campaign, diagnosis, airframe)}


def main(argv: list[str]) -> int:
    for name in argv or list(FIGURES):
        if name not in FIGURES:
            print(f"make_gallery: unknown figure {name!r}; choose from {', '.join(FIGURES)}", file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        FIGURES[name]()
        print(f"{name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
