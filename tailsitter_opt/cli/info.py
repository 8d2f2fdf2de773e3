"""``tailsitter-opt info``: command-line front end (arguments, output, exit codes)."""
from __future__ import annotations


def register_cli(sub):
    p = sub.add_parser("info", help="show a vehicle's parameters and the model's states, inputs and effects")
    p.add_argument("--vehicle", metavar="FILE", help="vehicle TOML file (default: the paper's vehicle)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args):
    from tailsitter_opt.cli import emit_json
    from tailsitter_opt.model.dynamics import Model
    from tailsitter_opt.model.vehicle import load_vehicle
    veh = load_vehicle(args.vehicle)
    model = Model(veh)
    info = {
        "vehicle": veh.name, "path": veh.path, "mass_kg": veh.mass, "weight_N": veh.weight,
        "inertia_kgm2": veh.inertia, "propeller": veh.propeller_table, "aero_table": veh.aero_table,
        "states": [f"{s} [{model.state_units[s]}]" for s in model.state_names],
        "inputs": model.input_names, "disturbance": model.disturbance_names,
        "electrical": model.electrical,
    }
    if args.json:
        emit_json(info)
    else:
        for k, v in info.items():
            print(f"{k:>12}: {v}")
    return 0
