"""``tailsitter-opt linearize``: command-line front end (arguments, output, exit codes)."""
from __future__ import annotations

import math

from tailsitter_opt.cli._common import LIMITS, add_allow_large


def register_cli(sub):
    p = sub.add_parser("linearize", help="linear model and modes about a level-flight trim")
    p.add_argument("--pitch", default="12", help="pitch [deg] of the level-flight trim: one value or a range "
                                                   "'start:stop:step' (default 12)")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle TOML file (default: the paper's vehicle)")
    p.add_argument("--climb", type=float, default=0.0, metavar="DEG", help="air-path angle [deg]")
    p.add_argument("--subset", choices=("full", "longitudinal", "lateral"), default="full")
    p.add_argument("--no-motor-states", action="store_true", help="residualise the rotor speeds")
    p.add_argument("--no-position", action="store_true", help="drop the position states")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_allow_large(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import numpy as np

    from tailsitter_opt.analysis.linear import linearize, modal_analysis
    from tailsitter_opt.analysis.trim import trim_curve
    from tailsitter_opt.cli import UsageError, emit_json, parse_range
    from tailsitter_opt.model.vehicle import load_vehicle
    pitch = parse_range(args.pitch, "pitch", max_points=None if args.allow_large else LIMITS["trim_points"][0])
    if not np.all((pitch >= -30) & (pitch <= 150)):
        raise UsageError(f"--pitch: values must lie in [-30, 150] deg, got {args.pitch!r}")
    if not (math.isfinite(args.climb) and abs(args.climb) <= 89):
        raise UsageError(f"--climb: must lie in [-89, 89] deg, got {args.climb}")
    veh = load_vehicle(args.vehicle)
    curve = trim_curve(veh, pitch, flight_path_deg=args.climb)
    results = []
    for tp in curve:
        if not tp.feasible:
            results.append({"pitch_deg": tp.pitch_deg, "feasible": False, "reason": tp.reason})
            continue
        sys_ = linearize(veh, tp, subset=args.subset, motor_states=not args.no_motor_states,
                         position=not args.no_position, statespace=False)  # no python-control import
        ma = modal_analysis(sys_)
        results.append({"pitch_deg": tp.pitch_deg, "feasible": True, "airspeed_mps": tp.airspeed_mps,
                        "states": list(sys_.state_labels), "inputs": list(sys_.input_labels),
                        "A": np.asarray(sys_.A), "B": np.asarray(sys_.B), **ma.to_dict(), "_ma": ma})
    if args.json:
        clean = [{k: v for k, v in r.items() if k != "_ma"} for r in results]
        if len(clean) == 1:
            obj = clean[0]
        else:
            obj = {"points": clean}
        if len(clean) == 1 and not clean[0]["feasible"]:
            emit_json(obj)
            return 1
        emit_json(obj)
    else:
        for r in results:
            if not r["feasible"]:
                print(f"pitch {r['pitch_deg']:g} deg: infeasible trim ({r['reason']})")
                continue
            print(f"pitch {r['pitch_deg']:g} deg, airspeed {r['airspeed_mps']:.3f} m/s, {len(r['states'])} states, "
                  f"controllability rank {r['controllability_rank']}, {r['stability']}")
            print(r["_ma"].table())
    return 0 if all(r["feasible"] for r in results) else 1
