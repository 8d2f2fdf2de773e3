"""Write a diagnosis' answer back: the vehicle file with the fitted parameters and their sources.

Fitted parameters that are vehicle-file fields are written into them, with the source
``"fitted by diagnose on LOG: value [95 % CI]"``:

* bench: ``motor_resistance.dR`` -> ``motor.resistance`` (+ dR), ``back_emf.k_E`` ->
  ``motor.back_emf_constant`` (x k_E);
* flight: ``cg_offset.d*`` -> every rotor position (- d: positions are measured from the CG;
  the aerodynamic lever arm has no field and is listed),
  ``battery_sag.voltage_offset`` -> ``battery.voltage`` (+ offset).

Everything else the diagnosis found (effects with no vehicle-file field, characterised residual
terms, ESC efficiency, ...) is listed in the file's header comment with its value and interval,
so a reader sees what the corrected model still lacks.  Relative table paths are written
absolute, so the file works from any folder.  An existing file is replaced only with ``force``.
"""
from __future__ import annotations

import copy
import math
from pathlib import Path

__all__ = ["write_fitted_bench", "write_fitted_flight", "dump_vehicle_toml"]

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python < 3.11
    import tomli as tomllib


def _val(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) and not math.isfinite(v) else repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_val(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_vehicle_toml(doc: dict, header=()) -> str:
    """A vehicle document (as parsed from TOML) back as TOML text, with ``header`` comment lines."""
    lines = [f"# {h}" for h in header] + ([""] if header else [])
    for sec, body in doc.items():
        if sec == "rotor":
            continue
        lines.append(f"[{sec}]")
        lines += [f"{k} = {_val(v)}" for k, v in body.items()]
        lines.append("")
    for r in doc.get("rotor", []):
        lines.append("[[rotor]]")
        lines += [f"{k} = {_val(v)}" for k, v in r.items()]
        lines.append("")
    return "\n".join(lines)


def _load_doc(vehicle_path):
    from tailsitter_opt.model.vehicle import default_vehicle_path
    p = Path(vehicle_path) if vehicle_path is not None else default_vehicle_path()
    with p.open("rb") as fh:
        doc = tomllib.load(fh)
    base = p.resolve().parent
    for sec, key in (("propeller", "table"), ("airframe", "aero_table")):
        v = doc.get(sec, {}).get(key, {}).get("value")
        if isinstance(v, str) and ("/" in v or "\\" in v) and not Path(v).is_absolute():
            doc[sec][key]["value"] = str((base / v).resolve())
    return doc, p


def _ci(q) -> str:
    return f"{q['value']:.6g} [{q['ci95'][0]:.6g}, {q['ci95'][1]:.6g}] {q['unit']}"


def _finish(doc, src_path, out, header, force):
    from tailsitter_opt.model.vehicle import vehicle_from_dict
    out = Path(out)
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; pass force=True (CLI: --force) to overwrite")
    vehicle_from_dict(copy.deepcopy(doc), path=str(out))          # the written file must load
    doc.setdefault("meta", {})
    doc["meta"]["description"] = (doc["meta"].get("description", "") + " (fitted)").strip()
    out.write_text(dump_vehicle_toml(doc, [f"Written by tailsitter-opt diagnose from {src_path}."] + header))
    return out


def write_fitted_bench(result, vehicle_path, out, log_name: str, force: bool = False) -> Path:
    """Write the vehicle of a bench diagnosis with its selected fitted parameters (see the module docstring)."""
    doc, src = _load_doc(vehicle_path)
    entry = (result["selection"] or {}).get("entry") or {}
    header = []
    for q in entry.get("parameters", []):
        tag = f"fitted by diagnose on {log_name}: {_ci(q)}"
        if q["name"] == "motor_resistance.dR":
            f = doc["motor"]["resistance"]
            f["value"] = float(f["value"]) + q["value"]
            f["source"] = tag + f" (+ the previous {f['value'] - q['value']:.6g} ohm)"
        elif q["name"] == "back_emf.k_E":
            f = doc["motor"]["back_emf_constant"]
            f["value"] = float(f["value"]) * q["value"]
            f["source"] = tag + " (scale of the previous value)"
        else:
            header.append(f"also fitted (no vehicle-file field): {q['name']} = {tag}")
    if not entry:
        header.append(f"diagnose on {log_name} selected no effect ({result['verdict_kind']}): file unchanged")
    return _finish(doc, src, out, header, force)


def write_fitted_flight(result, vehicle_path, out, log_name: str, force: bool = False) -> Path:
    """Write the vehicle of a flight diagnosis with the fitted effects it can hold (see the module docstring)."""
    doc, src = _load_doc(vehicle_path)
    header = []
    for e in result.selected_entries():
        for q in e["parameters"]:
            eff, nm = q["name"].split(".", 1)
            tag = f"fitted by diagnose on {log_name}: {_ci(q)}"
            if eff == "cg_offset" and nm in ("dx", "dy", "dz"):
                if not any("aerodynamic lever arm" in h for h in header):
                    header.append("cg_offset: the rotor positions are moved; the aerodynamic forces' lever arm about "
                                  "the new CG has no vehicle-file field (add CGOffset to Model for it)")
                k = "xyz".index(nm[1])
                for r in doc.get("rotor", []):
                    r["position"]["value"][k] = float(r["position"]["value"][k]) - q["value"]
                    r["position"]["source"] = f"{r['position']['source']}; CG moved: {q['name']} {tag}"
            elif eff == "battery_sag" and nm == "voltage_offset":
                f = doc["battery"]["voltage"]
                f["value"] = float(f["value"]) + q["value"]
                f["source"] = tag + " (offset added)"
            else:
                header.append(f"also found (no vehicle-file field; add the effect to Model): {q['name']} = {tag}")
    for c in result.characterised:
        header.append(f"characterised residual (add tailsitter_opt.diagnosis.characterise.ResidualTerms): "
                      f"{c['channel']}: {c['reading']}")
    if not header and not result.selected_entries():
        header.append(f"diagnose on {log_name}: {result.verdict_kind}; file unchanged")
    return _finish(doc, src, out, header, force)
