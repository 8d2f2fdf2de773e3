"""Design sweeps: one job (trim curve, transition, Monte Carlo) over a grid of vehicle parameters.

``sweep(vehicle, {"body.mass": [1.3, 1.5, 1.7], "rotors.tilt_deg": [0, 5, 10]}, job="trim_curve")``
builds one vehicle per grid point (the cartesian product of the lists) by changing the named
fields of its vehicle file (``section.field`` as in the TOML file; ``rotors.FIELD`` sets the
field of every rotor, ``rotor[i].FIELD`` of one), validated like a file, runs the job on each
and returns a :class:`SweepResult` table.  Grid points run in process (``workers=1``) or as Dask
tasks (``workers=K``: a ``LocalCluster``; ``scheduler=``: an existing cluster), the same engine as
:func:`~tailsitter_opt.campaign.montecarlo.montecarlo`.

Jobs and their metrics
----------------------
``trim_curve``
    Level-flight trim at pitch 5..90 deg every 5 deg: ``feasible_points``, ``hover_pwm`` (mean
    duty in hover), ``cruise_airspeed_mps`` (at 10 deg), ``min_power_W`` and
    ``min_power_airspeed_mps`` (the most economical feasible point).
``transition``
    The campaign's optimised hover-to-cruise transition
    (:data:`~tailsitter_opt.campaign.scenarios.TRANSITION_OPTIONS`): ``status``, ``duration_s``,
    ``energy_J``, ``altitude_change_m``.
``montecarlo``
    A Monte Carlo campaign per point (keywords of :func:`montecarlo`, run in the task's
    process): ``success_rate`` with its Wilson 95 % interval ``success_ci95_low`` / ``_high``,
    ``altitude_error_p95_m`` with its percentile-bootstrap 95 % interval
    ``altitude_error_p95_ci95_low_m`` / ``_high_m`` (:mod:`tailsitter_opt.campaign.stats`),
    ``attitude_rms_p95_deg``.
"""
from __future__ import annotations

import csv
import itertools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomllib

from tailsitter_opt import _interrupt
from tailsitter_opt._backend import to_jsonable
from tailsitter_opt.analysis.trim import trim_curve
from tailsitter_opt.campaign.engine import run_tasks
from tailsitter_opt.campaign.montecarlo import montecarlo
from tailsitter_opt.campaign.scenarios import CRUISE_PITCH_DEG, TRANSITION_OPTIONS
from tailsitter_opt.model.vehicle import as_vehicle, default_vehicle_path, vehicle_from_dict
from tailsitter_opt.plots.campaign import plot_sweep
from tailsitter_opt.transition import TransitionError, optimize_transition

__all__ = ["sweep", "SweepResult", "vehicle_with", "JOBS"]

JOBS = ("trim_curve", "transition", "montecarlo")
DEFAULT_METRIC = {"trim_curve": "min_power_W", "transition": "duration_s", "montecarlo": "success_rate"}


def vehicle_with(vehicle, changes: dict):
    """A copy of ``vehicle`` with fields of its vehicle file changed.

    Parameters
    ----------
    vehicle : Vehicle
        A vehicle loaded from a file (``vehicle.path``).
    changes : dict
        ``{"section.field": value}``, ``{"rotors.field": value}`` (every rotor) or
        ``{"rotor[i].field": value}``; values in the file's units.

    Returns
    -------
    Vehicle
        Validated like a vehicle file (a bad value raises ValueError naming the field).
    """
    path = Path(vehicle.path) if vehicle.path else default_vehicle_path()
    with path.open("rb") as fh:
        doc = tomllib.load(fh)
    for name, value in changes.items():
        sec, dot, fld = name.partition(".")
        if not dot:
            raise ValueError(f"sweep parameter {name!r}: expected 'section.field', 'rotors.field' or 'rotor[i].field'")
        value = value.tolist() if isinstance(value, np.ndarray) else value
        if sec == "rotors":
            targets = doc.get("rotor", [])
        elif sec.startswith("rotor[") and sec.endswith("]"):
            try:
                targets = [doc["rotor"][int(sec[6:-1])]]
            except (ValueError, IndexError, KeyError):
                raise ValueError(f"sweep parameter {name!r}: no such rotor") from None
        else:
            if sec not in doc or not isinstance(doc[sec], dict):
                raise ValueError(f"sweep parameter {name!r}: the vehicle file has no section {sec!r}")
            targets = [doc[sec]]
        for t in targets:
            if fld not in t:
                raise ValueError(f"sweep parameter {name!r}: the vehicle file has no field {fld!r} there")
            t[fld] = {**t[fld], "value": value} if isinstance(t[fld], dict) else value
    return vehicle_from_dict(doc, path=str(path))


# ============================================================================ jobs (module level: picklable)
def _job_trim_curve(veh, _kw) -> dict:
    curve = trim_curve(veh, np.arange(5.0, 90.1, 5.0))
    pts = [tp for tp in curve if tp.feasible]
    out = {"feasible_points": len(pts), "hover_pwm": float("nan"), "cruise_airspeed_mps": float("nan"),
           "min_power_W": float("nan"), "min_power_airspeed_mps": float("nan")}
    for tp in pts:
        if abs(tp.pitch_deg - 90.0) < 1e-9:
            out["hover_pwm"] = float(np.mean(tp.pwm))
        if abs(tp.pitch_deg - 10.0) < 1e-9:
            out["cruise_airspeed_mps"] = float(tp.airspeed_mps)
    if pts:
        best = min(pts, key=lambda tp: tp.power_W)
        out["min_power_W"], out["min_power_airspeed_mps"] = float(best.power_W), float(best.airspeed_mps)
    return out


def _job_transition(veh, _kw) -> dict:
    try:
        tr = optimize_transition(veh, "hover", CRUISE_PITCH_DEG, **TRANSITION_OPTIONS)
    except (TransitionError, ValueError) as e:
        _interrupt.check()                  # Ctrl-C inside IPOPT ends it with a failed status: stop
        return {"status": f"failed: {str(e).splitlines()[0][:80]}", "duration_s": float("nan"),
                "energy_J": float("nan"), "altitude_change_m": float("nan")}
    d = tr.to_dict()
    return {"status": str(d.get("status", "")), "duration_s": float(d["duration_s"]),
            "energy_J": float(d.get("energy_J", float("nan"))),
            "altitude_change_m": float(d.get("altitude_change_m", float("nan")))}


def _job_montecarlo(veh, kw) -> dict:
    d = montecarlo(veh, **{**kw, "workers": 1, "scheduler": None, "progress": False}).to_dict()
    ci = {k: [float("nan") if v is None else v for v in iv] for k, iv in d["ci95"].items() if k != "methods"}
    return {"success_rate": d["success_rate"], "success_ci95_low": ci["success_rate"][0],
            "success_ci95_high": ci["success_rate"][1], "altitude_error_p95_m": d["altitude_error_m"]["p95"],
            "altitude_error_p95_ci95_low_m": ci["altitude_error_p95_m"][0],
            "altitude_error_p95_ci95_high_m": ci["altitude_error_p95_m"][1],
            "attitude_rms_p95_deg": d["attitude_rms_deg"]["p95"]}


_JOB_FN = {"trim_curve": _job_trim_curve, "transition": _job_transition, "montecarlo": _job_montecarlo}


def run_point(vehicle, job, changes, job_kw) -> dict:
    """One grid point: the changed vehicle, the job, its metrics (a table row)."""
    t0 = time.perf_counter()
    veh = vehicle_with(vehicle, changes)
    row = {**changes, **_JOB_FN[job](veh, job_kw)}
    row["wall_s"] = time.perf_counter() - t0
    return row


# ============================================================================ result
@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: one table row per grid point.

    Parameters
    ----------
    parameters : list of str
        The swept vehicle-file fields, in grid order.
    values : dict
        Their values.
    job : str
        The job run at each point.
    rows : list of dict
        Per point: the parameter values, then the job's metrics (see the module docstring), ``wall_s``.
    metric : str
        The metric :meth:`plot` shows by default.
    wall_s : float
        Wall-clock time [s].
    scheduler : str
        ``"in-process"``, ``"LocalCluster"`` or the scheduler address.
    workers : int
        Number of workers.
    """
    parameters: list
    values: dict
    job: str
    rows: list
    metric: str
    wall_s: float
    scheduler: str
    workers: int

    def grid(self, metric=None) -> np.ndarray:
        """The metric on the grid (one axis per parameter, in order)."""
        metric = metric or self.metric
        shape = [len(self.values[p]) for p in self.parameters]
        return np.array([r[metric] for r in self.rows], dtype=float).reshape(shape)

    def to_dict(self) -> dict:
        """JSON-safe dict of every field."""
        return to_jsonable({"parameters": self.parameters, "values": self.values, "job": self.job,
                            "rows": self.rows, "metric": self.metric, "wall_s": self.wall_s,
                            "scheduler": self.scheduler, "workers": self.workers})

    def summary(self) -> str:
        """The grid, the best and worst point of the default metric."""
        z = self.grid()
        fin = np.isfinite(z)
        head = (f"sweep {self.job} over {' x '.join(f'{p} ({len(self.values[p])})' for p in self.parameters)}: "
                f"{len(self.rows)} points in {self.wall_s:.1f} s ({self.scheduler}, {self.workers} worker(s))")
        if not fin.any():
            return head + f"\n{self.metric}: no finite value"
        flat = [r for r in self.rows if isinstance(r[self.metric], (int, float)) and math.isfinite(r[self.metric])]
        lo, hi = min(flat, key=lambda r: r[self.metric]), max(flat, key=lambda r: r[self.metric])
        at = lambda r: ", ".join(f"{p} = {r[p]}" for p in self.parameters)
        return (head + f"\n{self.metric}: min {lo[self.metric]:.4g} at {at(lo)}; max {hi[self.metric]:.4g} at {at(hi)}")

    def write_csv(self, path, overwrite: bool = False) -> Path:
        """Write the table (refuses an existing file unless ``overwrite``)."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True (CLI: --force) to replace it")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(self.rows[0]))
            w.writeheader()
            w.writerows(self.rows)
        tmp.replace(path)
        return path

    def plot(self, ax=None):
        """The default metric over the grid (:func:`tailsitter_opt.plots.campaign.plot_sweep`)."""
        return plot_sweep(self, ax=ax)


def sweep(vehicle=None, parameters: dict | None = None, *, job: str = "trim_curve", workers: int = 1,
          scheduler: str | None = None, progress: bool = False, **job_kw) -> SweepResult:
    """Run ``job`` at every point of a grid of vehicle parameters (see the module docstring).

    Parameters
    ----------
    vehicle : Vehicle, path or None
        The base vehicle (None: the built-in default).
    parameters : dict
        ``{"section.field": [values...], ...}`` (one or more fields; the grid is their product).
    job : {"trim_curve", "transition", "montecarlo"}
        What to run at each point.
    workers : int
        1: in process; K > 1: a Dask ``LocalCluster`` of K workers.
    scheduler : str, optional
        Address of an existing Dask scheduler.
    progress : bool
        Show a progress bar on stderr.
    **job_kw
        Keywords of the job (``montecarlo``: those of :func:`montecarlo`, e.g. ``scenario``, ``runs``).

    Returns
    -------
    SweepResult
        One row per grid point, in grid order.

    Raises
    ------
    ValueError
        An unknown job, an empty grid or a field the vehicle file does not have.
    """
    wall0 = time.perf_counter()
    if job not in JOBS:
        raise ValueError(f"job must be one of {list(JOBS)}, got {job!r}")
    if not parameters:
        raise ValueError("sweep: give at least one parameter with a list of values")
    if job != "montecarlo" and job_kw:
        raise ValueError(f"sweep job {job!r} takes no options, got {sorted(job_kw)}")
    veh = as_vehicle(vehicle)
    names = list(parameters)
    values = {n: list(np.atleast_1d(np.asarray(v, float)).tolist()) for n, v in parameters.items()}
    for n in names:
        if not values[n]:
            raise ValueError(f"sweep parameter {n!r}: no values")
    points = [dict(zip(names, combo)) for combo in itertools.product(*(values[n] for n in names))]
    vehicle_with(veh, points[0])          # a bad field name fails here, before any work
    rows, sched = _run(veh, job, points, job_kw, int(workers), scheduler, progress)
    return SweepResult(parameters=names, values=values, job=job, rows=rows, metric=DEFAULT_METRIC[job],
                       wall_s=time.perf_counter() - wall0, scheduler=sched, workers=int(workers))


def _grid_task(shared, changes):
    veh, job, job_kw = shared
    return run_point(veh, job, changes, job_kw)


def _run(veh, job, points, job_kw, workers, scheduler, progress):
    return run_tasks(_grid_task, (veh, job, job_kw), points, workers=workers, scheduler=scheduler,
                     progress=progress, desc=f"sweep {job}", unit="point")
