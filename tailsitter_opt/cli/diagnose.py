"""``tailsitter-opt diagnose``: command-line front end (arguments, output, exit codes)."""
from __future__ import annotations

from pathlib import Path

from tailsitter_opt.cli._common import OutputPlan


def register_cli(sub):
    ap = sub.add_parser("diagnose", help="sim-to-real gap diagnosis of a flight log",
                        description="Where the model misses a flight log, which unmodelled effect explains it, "
                                    "and how far the gap shrinks with it.")
    ap.add_argument("log", metavar="LOG.csv", help="flight log (CSV + JSON sidecar) or PX4 .ulg")
    ap.add_argument("--vehicle", metavar="FILE", help="vehicle TOML (default: built-in)")
    ap.add_argument("--report", metavar="DIR", help="write report.md, diagnosis.json and PNG plots here")
    ap.add_argument("--force", action="store_true", help="overwrite an existing report")
    ap.add_argument("--candidates", metavar="A,B", help="library effects to try (default: all)")
    ap.add_argument("--no-rollouts", action="store_true", help="skip the rollout errors")
    ap.add_argument("--bench", action="store_true",
                    help="LOG is a propulsion bench log (airspeed, rpm, voltage, current, thrust, torque): "
                         "diagnose it against the propeller and motor model alone")
    ap.add_argument("--json", action="store_true", help="print the JSON report on stdout")
    ap.set_defaults(func=run)
    sp = sub.add_parser("diagnose-selftest", help="withheld-effect check of the diagnosis",
                        description="Fly manoeuvres on truth models with one hidden library effect each (and one "
                                    "outside the library), diagnose, and score.")
    sp.add_argument("--effects", metavar="A,B", help="only these library effects")
    sp.add_argument("--seed", type=int, default=1)
    sp.add_argument("--json", action="store_true", help="print the JSON result on stdout")
    sp.set_defaults(func=run_selftest_cli)


def _names_arg(text, known, flag, known_label):
    """A comma-separated list of effect names from the command line (None if not given)."""
    from tailsitter_opt.cli import UsageError
    if not text:
        return None
    names = [c.strip() for c in text.split(",") if c.strip()]
    bad = [c for c in names if c not in known]
    if bad:
        raise UsageError(f"{flag}: unknown effect(s) {bad}; {known_label} {list(known)}")
    return names


def run(args) -> int:
    from tailsitter_opt.cli import emit_json
    from tailsitter_opt.model.effects_library import LIBRARY
    cands = None if args.bench else _names_arg(args.candidates, LIBRARY, "--candidates", "the library has")
    plan = _report_plan(args)
    if args.bench:
        return _run_bench(args, plan)
    from tailsitter_opt.diagnosis.pipeline import diagnose
    res = diagnose(args.log, args.vehicle, cands, rollouts=not args.no_rollouts, progress=not args.json)
    if args.report:
        with plan:  # written into a temporary folder, moved in when complete
            res.report(plan.tmp("--report"), force=True)
    if args.json:
        emit_json(res.to_dict())
    else:
        print(res.summary())
        if args.report:
            print(f"report: {Path(args.report) / 'report.md'}")
    return 0


def _report_plan(args) -> OutputPlan:
    """The ``--report`` folder, checked before any work (a folder, not a file; not the log)."""
    plan = OutputPlan(force=args.force)
    plan.input("LOG", args.log)
    plan.input("LOG's sidecar", Path(args.log).with_suffix(".json"))
    plan.input("--vehicle", args.vehicle)
    plan.folder("--report", args.report,
                files=("bench_diagnosis.json",) if args.bench else ("report.md", "diagnosis.json"))
    return plan.check()


def _run_bench(args, plan) -> int:
    """``diagnose --bench``: a propulsion bench log against the propeller and motor model."""
    import json as _json

    from tailsitter_opt.cli import emit_json
    from tailsitter_opt.diagnosis.bench import BENCH_CANDIDATES, diagnose_bench
    from tailsitter_opt.io.bench_log import read_bench_log
    from tailsitter_opt.model.vehicle import load_vehicle
    cands = _names_arg(args.candidates, BENCH_CANDIDATES, "--candidates", "bench candidates:")
    res = diagnose_bench(read_bench_log(args.log), load_vehicle(args.vehicle), cands)
    out = res.to_dict()
    if args.report:
        with plan:
            (plan.tmp("--report") / "bench_diagnosis.json").write_text(_json.dumps(out, indent=1, default=str))
    if args.json:
        emit_json(out)
    else:
        print(res.summary())
        if args.report:
            print(f"report: {Path(args.report) / 'bench_diagnosis.json'}")
    return 0


def run_selftest_cli(args) -> int:
    import tailsitter_opt.diagnosis.validation as selftest
    from tailsitter_opt.cli import emit_json
    from tailsitter_opt.model.effects_library import LIBRARY
    names = _names_arg(args.effects, LIBRARY, "--effects", "the library has")
    out = selftest.run_selftest(effects=names, seed=args.seed, progress=not args.json)
    if args.json:
        emit_json(out.to_dict())
    else:
        print(out.summary())
    return 0
