"""The flights a campaign can fly: ``hover``, ``fig11``, ``transition``, ``back_transition``, ``cruise``.

* ``hover``, ``fig11``, ``back_transition``: the simulator's built-in command scenarios
  (:mod:`tailsitter_opt.sim.scenarios`).
* ``cruise``: level flight at the trim of pitch ``CRUISE_PITCH_DEG`` (10 deg, the Fig. 11 end
  point), started at the trim state in the moving air: a campaign run adds the horizontal air
  velocity at t = 0 (its mean wind and the turbulence's first sample) to the trim velocity
  (:data:`AIR_MASS_START`: a vehicle that has been cruising flies its trim airspeed, not its trim
  ground speed; the vertical gust, with a scale length of the altitude, is left to the flight),
  pitch and altitude set points held, 20 s.  Started at the trim ground speed, a run in a 5 m/s
  wind began with up to 5 m/s of airspeed error plus the first gust, a step at t = 0 (robust
  controller, moderate turbulence, seed 0, 200 runs: success 99.0 %, altitude error p95 1.03 m
  from the trim ground speed; 99.5 %, 0.86 m trimmed in the air).
* ``transition``: the optimised hover-to-cruise trajectory (``optimize_transition(vehicle,
  "hover", 10.0, **TRANSITION_OPTIONS)``: minimum time with the pitch rate bounded to 25 deg/s,
  duties kept in [0.1, 0.8] for control headroom, altitude band 0.5 m, roll and yaw within 0.5 deg,
  PWM-increment penalty 1e-2) flown as a reference (tracking mode, altitude mode), then 15 s of the
  cruise it ends in.  The transition is a longitudinal manoeuvre: with the optimiser's defaults (roll
  and yaw free within 5 deg, penalty 1e-3) the min-time solution used the lateral motion as a free
  resource, +-6 deg of roll and yaw with body-x and body-z accelerations up to 31 and 26 rad/s^2 and
  the collective switching between 7 and 31 N, more than the rotors' torque authority about the
  thrust axis gives a vehicle carrying a CG offset; bounding them costs 2.4 % of the time (1.506 ->
  1.543 s) and leaves roll/yaw accelerations of 2.5 rad/s^2.

  Robustness margin (this campaign scenario only; :func:`~tailsitter_opt.transition.optimize_transition`'s
  defaults are unchanged): a minimum-time trajectory rides its bounds, so at the vehicle's full
  pitch rate it spends the whole moment authority on the manoeuvre and leaves none for a gust or a
  CG offset.  With the bound at 60 deg/s the solution (1.543 s) needs pitch accelerations up to
  31.2 rad/s^2 (0.78 N m) and holds a duty on its 0.1 floor; at 30 deg/s (2.720 s, +76 % of the
  time) the peak is 21.0 rad/s^2 (0.53 N m, a third less) and no duty falls below 0.285, so every
  rotor can still be throttled down as well as up.  Measured (200 runs, seed 0, moderate
  turbulence, wind <= 5 m/s, default perturbations, robust controller before its gust feed-forward
  and pitch observer, truth model before the lag / sag composition fix): success 87.0 % at 60 deg/s,
  97.5 % at 30 deg/s (altitude error p95 5.01 -> 3.48 m).  The bound is now 25 deg/s (3.262 s, +20 %
  on 30 deg/s; the largest pitch acceleration between the solution's nodes 10.2 -> 6.8 rad/s^2, the
  lowest duty 0.285 -> 0.311).  Measured on the present controller (thrust-axis yield), 200 runs
  each: seed 0 100 %, altitude error p95 0.97 -> 0.86 m; seed 1 99.5 %, 1.04 -> 0.85 m.  Its runs
  above 1 m peaked 0.4-1.5 s after the reference's end, still pitched 33-49 deg with the reference
  at 10 deg: the pitch-over had spent the moment margin of a heavier vehicle on a weaker battery
  (mass and battery resistance lead the drivers).  At 20 deg/s (4.08 s): 99.5 % and 0.90 / 0.89 m.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from tailsitter_opt._backend import BoundedCache
from tailsitter_opt.analysis.trim import trim
from tailsitter_opt.model.layout import StateLayout
from tailsitter_opt.sim.reference import Reference
from tailsitter_opt.sim.scenarios import Scenario, get_scenario
from tailsitter_opt.sim.setpoints import CommandSet
from tailsitter_opt.transition import optimize_transition

__all__ = ["CAMPAIGN_SCENARIOS", "campaign_scenario", "CRUISE_PITCH_DEG", "AIR_MASS_START"]

CAMPAIGN_SCENARIOS = ("hover", "fig11", "transition", "back_transition", "cruise")
CRUISE_PITCH_DEG = 10.0
#: campaign scenarios whose runs start in the moving air: the run's mean wind is added to the initial
#: velocity (the hover starts hold their position over the ground, as a hovering vehicle does)
AIR_MASS_START = ("cruise",)
TRANSITION_TAIL_S = 15.0
#: the optimised transition a controller can follow: pitch rate bounded to 25 deg/s, well below the 60
#: deg/s a min-time solution would use (moment margin, see the module docstring), PWM headroom kept
TRANSITION_OPTIONS = {"objective": "min-time", "pitch_rate_max_deg": 25.0, "pwm_bounds": (0.1, 0.8),
                      "altitude_band": 0.5, "max_roll_yaw_deg": 0.5, "smoothing": 1e-2}
_CACHE = BoundedCache(16)


def campaign_scenario(vehicle, name: str, duration: float | None = None):
    """The :class:`~tailsitter_opt.sim.scenarios.Scenario` of campaign scenario ``name``.

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle (the cruise trim and the transition are solved on its nominal model).
    name : str
        One of :data:`CAMPAIGN_SCENARIOS`.
    duration : float, optional
        Flight time [s] (default: the scenario's).

    Returns
    -------
    Scenario
        Built once per process and vehicle (cached).
    """
    if name not in CAMPAIGN_SCENARIOS:
        raise ValueError(f"unknown campaign scenario {name!r}; choose from {list(CAMPAIGN_SCENARIOS)}")
    sc = _CACHE.get_or_build((repr(vehicle), name), lambda: _build(vehicle, name))
    return sc if duration is None else replace(sc, duration=float(duration))


def _build(vehicle, name):
    if name in ("hover", "fig11", "back_transition"):
        return get_scenario(name)
    if name == "cruise":
        return _cruise(vehicle)
    return _transition(vehicle)


def _cruise(vehicle):
    tp = trim(vehicle, CRUISE_PITCH_DEG)
    if not tp.feasible:
        raise ValueError(f"cruise scenario: trim at pitch {CRUISE_PITCH_DEG} deg infeasible ({tp.reason})")
    x0 = tp.state.copy()
    pos = vehicle_layout(vehicle).slice("position")
    x0[pos] = (0.0, 0.0, -10.0)
    cmds = CommandSet(pitch=math.radians(CRUISE_PITCH_DEG), altitude=-10.0)
    return Scenario("cruise", cmds, duration=20.0, initial_state=tuple(x0),
                    initial_euler_deg=(CRUISE_PITCH_DEG, 0.0, 0.0),
                    description=f"level cruise from the trim at pitch {CRUISE_PITCH_DEG} deg "
                                f"({tp.airspeed_mps:.2f} m/s), pitch and altitude (-10 m) held")


def _transition(vehicle):
    traj = optimize_transition(vehicle, "hover", CRUISE_PITCH_DEG, **TRANSITION_OPTIONS)
    ref = Reference.from_trajectory(traj, dt=0.004, mode="altitude")
    lay = vehicle_layout(vehicle)
    x0 = traj.x[0].copy()
    shift = -10.0 - x0[lay.index("p_d")]      # fly it 10 m above ground whatever altitude it was solved at
    x0[lay.index("p_d")] += shift
    pos = np.array(ref.position, float)
    pos[:, 2] += shift
    ref = replace(ref, position=pos)
    return Scenario.from_reference(ref, name="transition", tail_s=TRANSITION_TAIL_S, initial_state=tuple(x0),
                                   description=f"optimised min-time transition hover -> {CRUISE_PITCH_DEG} deg "
                                               f"({traj.t[-1]:.2f} s) tracked, then {TRANSITION_TAIL_S} s cruise")


def vehicle_layout(vehicle):
    """The state layout of the vehicle's nominal model."""
    return StateLayout.for_rotors(vehicle.n_rotors)
