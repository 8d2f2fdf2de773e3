"""``tailsitter-opt import-log``: a user's own log (MATLAB ``.mat`` or CSV with any column names)
read through a column map (TOML) into the project's flight-log format (CSV + JSON sidecar)."""
from __future__ import annotations

from tailsitter_opt.cli._common import OutputPlan


def register_cli(sub):
    ap = sub.add_parser("import-log", help="convert a .mat or CSV log through a column map into a flight log",
                        description="Read a MATLAB .mat file (plain arrays or a struct) or a CSV file with any column "
                                    "names through a column map (TOML: where each signal is, its unit, the earth and "
                                    "body frames, the Euler sequence or quaternion order, the time base) and write it "
                                    "in the project's flight-log format.  The map format is documented in "
                                    "tailsitter_opt.io.column_map and the guide's diagnosis page.")
    ap.add_argument("log", metavar="FILE", help="the log: FILE.mat or a CSV file")
    ap.add_argument("--map", required=True, metavar="MAP.toml", help="the column map")
    ap.add_argument("--out", metavar="FILE.csv", help="write the flight log here (and FILE.json beside it)")
    ap.add_argument("--force", action="store_true", help="overwrite existing output files")
    ap.add_argument("--vehicle", metavar="FILE", help="vehicle TOML: checks the rotor count (default: built-in)")
    ap.add_argument("--json", action="store_true", help="print the log's description as JSON on stdout")
    ap.set_defaults(func=run)


def run(args) -> int:
    from tailsitter_opt.cli import emit_json
    from tailsitter_opt.io.column_map import read_mapped
    from tailsitter_opt.io.flightlog import write_log
    plan = OutputPlan(force=args.force)
    plan.input("LOG", args.log)
    plan.input("--map", args.map)
    veh = plan.vehicle("--vehicle", args.vehicle)
    plan.file("--out", args.out, sidecars=(".json",), suffixes=(".csv",))
    plan.check()
    log = read_mapped(args.log, args.map, vehicle=veh)
    with plan:
        if args.out:
            write_log(plan.tmp("--out"), log.t, log.columns, meta=log.meta)
    if args.json:
        emit_json({**log.to_dict(), "out": args.out})
    else:
        print(log.summary())
        for n in log.meta.get("import_notes") or []:
            print(f"note: {n}")
        if args.out:
            print(f"flight log: {args.out} (+ {plan.target('--out').with_suffix('.json').name})")
    return 0
