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
        "effects": [_effect_info(e) for e in veh.effects],
    }
    if args.json:
        emit_json(info)
    else:
        for k, v in info.items():
            if k != "effects":
                print(f"{k:>12}: {v}")
        print(f"{'effects':>12}: " + ("none (the vehicle file has no [[effect]] table)" if not veh.effects else
                                     f"{len(veh.effects)} carried by the vehicle file"))
        for e in info["effects"]:
            print(f"{'':>12}  [[effect]] {e['index']}: {e['name']} (kind {e['kind']}"
                  + (f", channel {e['channel']}" if e.get("channel") else "") + ")")
            for q in e["parameters"]:
                print(f"{'':>12}    {q['name']} = {q['value']:.6g} {q['unit']}  ({q['source'] or 'no source given'})")
    return 0


def _effect_info(e) -> dict:
    """One carried effect: name, kind, its parameters with values, units and sources."""
    from tailsitter_opt.model.effects_file import effect_entry
    entry = effect_entry(e)
    out = {"index": e.index, "name": e.name, "kind": entry["kind"], "description": e.description,
           "states": [f"{e.name}.{s}" for s in e.states]}
    if "channel" in entry:
        out["channel"] = entry["channel"]
    out["parameters"] = [{"name": k, "value": v["value"], "unit": v["unit"], "source": v["source"]}
                         for k, v in entry.items() if isinstance(v, dict)]
    return out
