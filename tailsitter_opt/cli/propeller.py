"""``tailsitter-opt propeller build``: a C_T(J, rpm), C_Q(J, rpm) table from blade geometry (BEM).

``build --compare`` takes the project's table CSV or an APC performance file (``PER3_*.dat``).
"""
from __future__ import annotations

#: most rotor speeds ``propeller build --rpm`` takes without ``--allow-large`` (about 0.1 s each),
#: and with it (about 3 h)
MAX_RPM_POINTS = 1000
MAX_RPM_POINTS_LARGE = 100_000
RPM_MAX = 60000.0


def register_cli(sub):
    p = sub.add_parser("propeller", help="propeller tables from blade geometry (BEM) or UIUC files")
    s = p.add_subparsers(dest="propeller_command", metavar="ACTION")
    b = s.add_parser("build", help="blade geometry (APC .PE0 or r/chord/twist CSV) -> propeller table CSV")
    b.add_argument("geometry", metavar="GEOMETRY", help="APC *-PERF.PE0 file or CSV with r_m,chord_m,twist_deg "
                                                        "(or r_R,c_R,twist_deg and '# radius_m:')")
    b.add_argument("--airfoil", metavar="POLAR", help="360-degree section polar (alpha, cl, cd); "
                                                       "default data/airfoils/clarky_tudelft_360.csv")
    b.add_argument("--rpm", default="1000:10000:1000", help="rotor speeds [rev/min] 'start:stop:step' or 'a,b,c'")
    b.add_argument("--compare", metavar="TABLE", help="reference propeller table CSV or APC performance file "
                                                       "(PER3_*.dat): report ct_rel_rms, cp_rel_rms")
    b.add_argument("--out", required=True, metavar="CSV", help="write the table here")
    b.add_argument("--plot", metavar="PNG", help="save C_T and C_P against J")
    b.add_argument("--force", action="store_true", help="overwrite existing --out/--plot files")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--allow-large", action="store_true",
                   help=f"build more than {MAX_RPM_POINTS} rotor speeds")
    b.set_defaults(func=run_build)
    u = s.add_parser("import-uiuc", help="UIUC propeller database files (J CT CP per rpm) -> propeller table CSV")
    u.add_argument("files", nargs="+", metavar="FILE", help="UIUC .txt files or a folder of them")
    u.add_argument("--diameter", metavar="M", help="diameter [m] of files whose names carry none (a name's "
                                                     "'_<D>x<P>_' diameter must agree within 1 %%)")
    u.add_argument("--out", required=True, metavar="CSV")
    u.add_argument("--force", action="store_true")
    u.add_argument("--json", action="store_true")
    u.set_defaults(func=run_import)
    p.set_defaults(func=lambda args: p.print_help() or 0)


def run_build(args) -> int:
    import numpy as np

    from tailsitter_opt.analysis.builds import build_propeller
    from tailsitter_opt.cli import UsageError, emit_json, parse_range
    from tailsitter_opt.cli._common import IMAGE_SUFFIXES, OutputPlan
    from tailsitter_opt.io.propeller_tables import propeller_table_csv
    bad = UsageError(f"--rpm: rotor speeds must lie in (0, {RPM_MAX:g}] rev/min, got {args.rpm!r}")
    ends = args.rpm.split(":")[:2] if ":" in args.rpm else []
    try:   # the ends of a range first, before its size
        if any(not 0 < float(e) <= RPM_MAX for e in ends):
            raise bad
    except ValueError:
        pass                      # parse_range names the malformed text
    if args.allow_large:
        try:
            rpm = parse_range(args.rpm, "rpm", max_points=MAX_RPM_POINTS_LARGE)
        except UsageError as e:
            if "--allow-large" not in str(e):
                raise
            raise UsageError(f"--rpm: {args.rpm!r} has more than {MAX_RPM_POINTS_LARGE} rotor speeds, the limit "
                             f"even with --allow-large") from None
    else:
        rpm = parse_range(args.rpm, "rpm", max_points=MAX_RPM_POINTS)
    if not (np.all(np.isfinite(rpm)) and np.all(rpm > 0) and np.all(rpm <= RPM_MAX)):
        raise bad
    plan = OutputPlan(force=args.force)
    plan.input("GEOMETRY", args.geometry)
    if args.airfoil is None:
        from tailsitter_opt._paths import data_dir
        plan.input("--airfoil", data_dir() / "airfoils" / "clarky_tudelft_360.csv",
                   "the default --airfoil polar (--airfoil not given)")
    else:
        plan.input("--airfoil", args.airfoil)
    plan.input("--compare", args.compare)
    plan.file("--out", args.out, suffixes=(".csv",))
    plan.file("--plot", args.plot, suffixes=IMAGE_SUFFIXES)
    with plan:
        res = build_propeller(args.geometry, args.airfoil, rpm, compare=_reference(args.compare),
                              progress=not (args.no_progress or args.json))
        hdr = [f"{res.blade.name}: BEM table (tailsitter_opt.model.bem) from {args.geometry}",
               f"  (blade source: {res.blade.source}); polar {res.polar}. Built by 'tailsitter-opt propeller build'."]
        plan.tmp("--out").write_text(propeller_table_csv(res.table, hdr))
        if args.plot:
            import matplotlib.pyplot as plt
            ax = res.plot()
            ax.figure.savefig(plan.tmp("--plot"), dpi=120)
            plt.close(ax.figure)
    if args.json:
        emit_json(res.to_dict())
    else:
        print(res.summary())
        print(f"wrote {args.out}")
    return 0


def _reference(path):
    """The ``--compare`` table: an APC performance file (``PROP RPM =`` blocks) is read by
    :func:`~tailsitter_opt.io.propeller_tables.read_apc_per3`, anything else as the project's CSV."""
    from tailsitter_opt.io.propeller_tables import is_apc_per3, read_apc_per3
    if path is None or not is_apc_per3(path):
        return path
    return read_apc_per3(path).table()


def run_import(args) -> int:
    from tailsitter_opt.cli import UsageError, emit_json
    from tailsitter_opt.cli._common import OutputPlan
    from tailsitter_opt.io.propeller_tables import check_diameter_m, propeller_table_csv, read_uiuc_tables
    if args.diameter is not None:
        try:
            args.diameter = check_diameter_m(args.diameter, "--diameter")
        except ValueError as e:
            raise UsageError(str(e)) from None
    plan = OutputPlan(force=args.force)
    for f in args.files:
        plan.input("FILE", f)
    plan.file("--out", args.out, suffixes=(".csv",))
    with plan:
        files = args.files[0] if len(args.files) == 1 else args.files
        tab = read_uiuc_tables(files, diameter_m=args.diameter)
        plan.tmp("--out").write_text(propeller_table_csv(tab, [f"Imported from UIUC-format files: {tab.source}"]))
    info = {"name": tab.name, "diameter_m": tab.diameter_m, "points": int(tab.J.size),
            "rpm": sorted({float(r) for r in tab.rpm}), "out": args.out}
    if args.json:
        emit_json(info)
    else:
        print(f"imported {info['points']} points ({len(info['rpm'])} rotor speeds), "
              f"D {tab.diameter_m:.4f} m -> {args.out}")
    return 0
