"""A campaign run flown again, alone, with :func:`~tailsitter_opt.sim.simulator.simulate`: the same flight.

:func:`replay_run` rebuilds the campaign from its result's settings (every one of them: scenario,
duration, turbulence, wind range, perturbations, controller, air data, seed, band, saturation
limit, rates, chunk, jit), draws run ``i``'s perturbations, wind and turbulence seed from the run's
own generator, and flies it with the campaign's shared parts (flown scenario, gain schedule), the
run's initial state, the controller's initial state as the campaign starts it (matched to the
scenario's start, not to the run's wind-shifted one: ``simulate(controller_state=...)``), the
run's wind and the air velocity its controller assumed: the campaign's own
:func:`~tailsitter_opt.campaign.montecarlo._batch_west` of the run (the air-data probe with its
noise and bias drawn from the run's stream ``(seed, run, 1)``, or the mean wind only), passed as
``simulate(wind_estimate=...)``.  The flight is the table's to the last bit: the same rollout (the
same chunk length, the same compiled library), the same inputs.

:func:`table_altitude_error_max` computes, from a replayed flight, the table's altitude-error max
up to the run's failure (a replay flies on past the band).
"""
from __future__ import annotations

import json

import numpy as np

from tailsitter_opt._backend import BoundedCache

__all__ = ["replay_run", "campaign_spec", "table_altitude_error_max"]

_SPECS = BoundedCache(4)


def _air_data_from_settings(s: dict):
    """The campaign's AirData: from ``settings["air_data_model"]`` (its fields), or for settings
    without it, the named air data (:func:`~tailsitter_opt.sim.robust.parse_air_data`) whose
    description they record."""
    from tailsitter_opt.sim.robust import AirData, parse_air_data
    if s["controller"] != "robust":
        return None                 # the paper's controller has the mean wind only
    model = s.get("air_data_model")
    if model is not None:
        return AirData(**model)
    for ad in (parse_air_data(name) for name in ("probe", "noisy probe", "mean wind")):
        if ad.describe() == s.get("air_data"):
            return ad
    raise ValueError(f"replay: the campaign settings' air data {s.get('air_data')!r} is none of the named ones and "
                     f"has no 'air_data_model' to rebuild it from")


def campaign_spec(vehicle, settings: dict):
    """The :class:`~tailsitter_opt.campaign.montecarlo.CampaignSpec` of a result's settings, with its
    shared parts built (once per process and campaign: replaying many runs sets up once).

    Raises
    ------
    ValueError
        Settings of another vehicle, or missing a setting the flight depends on (the message names it).
    """
    from tailsitter_opt.campaign.montecarlo import CampaignSpec, _with_shared_parts
    from tailsitter_opt.campaign.perturbations import Perturbations
    s = settings
    if s.get("vehicle") not in (None, vehicle.name):
        raise ValueError(f"replay: the campaign flew vehicle {s['vehicle']!r}, got {vehicle.name!r}")
    need = ("scenario", "turbulence", "wind_max_mps", "perturb", "controller", "seed", "duration_s", "jit", "chunk_s")
    missing = [k for k in need if k not in s]
    if missing:
        raise ValueError(f"replay: the campaign settings lack {missing}")
    pert = Perturbations(**{k: s["perturb"][k] for k in ("cg", "mass", "thrust", "lag", "sag")})
    kw = dict(vehicle=vehicle, scenario=s["scenario"], turbulence=s["turbulence"], wind_max=s["wind_max_mps"],
              perturb=pert, controller=s["controller"], seed=s["seed"], duration=s["duration_s"], jit=s["jit"],
              chunk_s=s["chunk_s"], air_data=_air_data_from_settings(s))
    for key, name in (("band_m", "band_m"), ("saturation_s", "saturation_s"), ("physics_rate", "physics_rate"),
                      ("control_rate", "control_rate")):
        if key in s:
            kw[name] = s[key]
    return _SPECS.get_or_build((repr(vehicle), json.dumps(s, sort_keys=True, default=str)),
                               lambda: _with_shared_parts(CampaignSpec(**kw)))


def replay_run(vehicle, settings: dict, run: int):
    """Fly run ``run`` of the campaign with ``settings`` again: its SimResult (up to the divergence
    for a run that diverged), the table's flight bit for bit."""
    from dataclasses import replace

    from tailsitter_opt.campaign.montecarlo import _batch_west, _batch_wind, _draw, run_initial_state
    from tailsitter_opt.sim.result import SimulationError
    from tailsitter_opt.sim.simulator import simulate
    from tailsitter_opt.sim.turbulence import Dryden
    if not (isinstance(run, (int, np.integer)) and 0 <= run):
        raise ValueError(f"replay: run must be a run index >= 0, got {run!r}")
    spec = campaign_spec(vehicle, settings)
    sh = spec.shipped
    d = _draw(spec, int(run), vehicle.n_rotors)
    # the air velocity the run's controller assumed in the campaign (its noise drawn from the run's stream)
    west = _batch_west(spec, sh, [d], _batch_wind(spec, sh, [d]))[0]
    turb = "none" if spec.turbulence == "none" else Dryden(spec.turbulence,
                                                         altitude=-spec.flight.initial_position[2])
    sc = replace(spec.flight, initial_state=tuple(run_initial_state(spec, d)))
    try:
        return simulate(vehicle, sc, effects=spec.perturb.effects(vehicle.n_rotors),
                        p=d.p if spec.perturb.active else None, wind=d.wind, turbulence=turb, seed=d.turb_seed,
                        controller=spec.controller, schedule=spec.schedule, jit=spec.jit, chunk_s=spec.chunk_s,
                        physics_rate=spec.physics_rate, control_rate=spec.control_rate, wind_estimate=west,
                        controller_state=sh.c0)
    except SimulationError as e:
        return e.result


def table_altitude_error_max(res, row: dict) -> float:
    """The table's ``altitude_error_max_m`` computed from a replayed flight ``res`` of run ``row``:
    the largest ``|p_d - p_d,ref|`` over the control periods up to the failure (all of them for a
    successful run)."""
    pd = res.x[:, res.state_names.index("p_d")]
    e = np.abs(pd - res.command[:, 3])
    if not row["success"]:
        dt = res.t[1] - res.t[0]
        e = e[: int(round(row["failure_time_s"] / dt)) + 1]
    e = e[np.isfinite(e)]
    return float(e.max()) if e.size else float("nan")
