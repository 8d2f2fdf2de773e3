"""``tailsitter-opt transition``: command-line front end (arguments, output, exit codes)."""
from __future__ import annotations

import math
import sys

import numpy as np

from tailsitter_opt.transition import OBJECTIVES, TransitionError, optimize_transition, step_command_transition


def register_cli(sub):
    p = sub.add_parser("transition", help="optimal hover-to-cruise (or back) transition, checked in closed loop")
    p.add_argument("--to-pitch", type=float, default=12.0, help="level-flight pitch of the cruise end [deg] (default 12)")
    p.add_argument("--back", action="store_true", help="back-transition: from cruise at --to-pitch to hover")
    p.add_argument("--objective", default="min-time", choices=list(OBJECTIVES),
                   help="objective (default min-time)")
    p.add_argument("--N", type=int, default=100, help="number of control intervals (default 100)")
    p.add_argument("--method", default="collocation", choices=["collocation", "shooting"])
    p.add_argument("--duration", type=float, default=None, help="fixed duration [s] (default: free)")
    p.add_argument("--altitude-band", type=float, default=1.0, help="allowed height change either way [m] (default 1)")
    p.add_argument("--pitch-rate-max", type=float, default=None, help="bound on |pitch rate| [deg/s]")
    p.add_argument("--vehicle", default=None, help="vehicle TOML file (default: the built-in vehicle)")
    p.add_argument("--no-closed-loop", action="store_true", help="skip the closed-loop check")
    p.add_argument("--track", default="altitude", choices=["altitude", "position"],
                   help="closed-loop check: altitude hold or full position tracking (default altitude)")
    p.add_argument("--plot", default=None, help="save a figure (side view, attitude, airspeed, PWM) to this file")
    p.add_argument("--log", default=None, help="save the trajectory as a flight log (CSV + JSON sidecar)")
    p.add_argument("--force", action="store_true", help="overwrite existing --plot/--log files")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from tailsitter_opt.cli import UsageError, emit_json
    from tailsitter_opt.model.vehicle import load_vehicle
    if args.N < 4:
        raise UsageError(f"--N must be >= 4, got {args.N}")
    if not 0 < args.to_pitch < 90:
        raise UsageError(f"--to-pitch must lie in (0, 90) deg, got {args.to_pitch}")
    if args.altitude_band < 0:
        raise UsageError(f"--altitude-band must be >= 0 m, got {args.altitude_band}")
    for flag, path in (("--plot", args.plot), ("--log", args.log)):
        if path is not None and not args.force:
            pp = Path(path)
            for q in ([pp, pp.with_suffix(".json")] if flag == "--log" else [pp]):
                if q.exists():
                    raise UsageError(f"{flag}: {q} exists; pass --force to overwrite")
    veh = load_vehicle(args.vehicle) if args.vehicle else load_vehicle()
    start, end = ("hover", args.to_pitch) if not args.back else (args.to_pitch, "hover")
    out = {}
    try:
        tr = optimize_transition(veh, start, end, args.objective, method=args.method, N=args.N,
                                 duration=args.duration, altitude_band=args.altitude_band,
                                 pitch_rate_max_deg=args.pitch_rate_max)
    except TransitionError as e:
        out = {"status": e.status, "success": False, "iterations": e.iterations,
               "constraint_violation": e.constraint_violation, "error": str(e)}
        if args.json:
            emit_json(_finite(out))
        else:
            print(f"tailsitter-opt transition: {e}", file=sys.stderr)
        return 1
    out = tr.to_dict()
    if not args.no_closed_loop:
        try:
            cl = tr.closed_loop(veh, mode=args.track)
            step = step_command_transition(veh, args.to_pitch, back=args.back)
            out["closed_loop"] = {k: v for k, v in cl.items() if k != "sim"}
            out["step_command"] = {k: v for k, v in step.items() if k != "sim"}
        except Exception as e:  # noqa: BLE001 - the optimisation result is still reported
            out["closed_loop"] = {"error": f"{type(e).__name__}: {e}"}
    if args.log:
        tr.to_log(args.log, overwrite=args.force)
        out["log"] = str(args.log)
    if args.plot:
        from tailsitter_opt.plots.transition import plot_transition
        plot_transition(tr, path=args.plot, closed_loop=None if args.no_closed_loop else cl.get("sim"))
        out["plot"] = str(args.plot)
    if args.json:
        emit_json(_finite(out))
    else:
        cl = out.get("closed_loop", {})
        print(f"{'back-' if args.back else ''}transition {'to' if not args.back else 'from'} pitch {args.to_pitch:g} deg, "
              f"{args.objective}, {args.method}, N={args.N}: {out['status']}")
        print(f"  duration {out['duration_s']:.3f} s, altitude change {out['altitude_change_m']:+.3f} m "
              f"(max dev {out['max_altitude_deviation_m']:.3f} m), energy {out['energy_J']:.1f} J")
        print(f"  IPOPT {out['solve_s']:.2f} s, {out['iterations']} iterations")
        if "max_altitude_error_m" in cl:
            print(f"  closed loop: max altitude error {cl['max_altitude_error_m']:.3f} m, attitude RMS "
                  f"{cl['attitude_rms_deg']:.2f} deg, final speed error {cl['final_speed_error_mps']:+.2f} m/s, "
                  f"inside band: {cl['inside_band']}")
            st = out["step_command"]
            print(f"  step command: time to cruise {st['time_to_cruise_s']:.2f} s, altitude drop "
                  f"{st['altitude_drop_m']:.3f} m")
    return 0


def _finite(d):
    """NaN/inf -> None, recursively (strict JSON)."""
    if isinstance(d, dict):
        return {k: _finite(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_finite(v) for v in d]
    if isinstance(d, (float, np.floating)):
        return float(d) if math.isfinite(d) else None
    if isinstance(d, np.ndarray):
        return _finite(d.tolist())
    return d
