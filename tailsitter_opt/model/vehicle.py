"""Vehicle description: a TOML file of parameters, each with its value, unit and source.

``load_vehicle()`` reads the built-in default (``data/vehicles/zhang2017.toml``, the reference
paper's tail-sitter); ``load_vehicle(path)`` reads a user's file.  Every parameter is written
``name = { value = ..., unit = "...", source = "..." }`` and the unit must be the one the schema
expects, so that degrees cannot slip in where radians belong.  A wrong file raises
``ValueError`` naming the field and the reason.
"""
from __future__ import annotations

import dataclasses
import math

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tailsitter_opt._paths import data_dir

__all__ = ["Vehicle", "Rotor", "load_vehicle", "default_vehicle_path", "SCHEMA"]

# section -> field -> (kind, unit, constraint)
# kind: "float", "vec3", "mat3", "str", "spin"; constraint: "pos", "nonneg", None
SCHEMA = {
    "environment": {
        "air_density": ("float", "kg/m^3", "nonneg"),
        "gravity": ("float", "m/s^2", "pos"),
    },
    "body": {
        "mass": ("float", "kg", "pos"),
        "inertia": ("mat3", "kg*m^2", "spd"),
    },
    "propeller": {
        "table": ("str", "-", None),
        "diameter": ("float", "m", "pos"),
        "rotor_inertia": ("float", "kg*m^2", "pos"),
        "blade_area": ("float", "m^2", "pos"),
    },
    "motor": {
        "back_emf_constant": ("float", "V*s/rad", "pos"),
        "torque_constant": ("float", "N*m/A", "pos"),
        "resistance": ("float", "ohm", "pos"),
        "inductance": ("float", "H", "pos"),
        "damping": ("float", "N*m*s/rad", "nonneg"),
    },
    "battery": {
        "voltage": ("float", "V", "pos"),
    },
    "airframe": {
        "aero_table": ("str", "-", None),
        "reference_area": ("float", "m^2", "pos"),
        "mean_chord": ("float", "m", "pos"),
        "span": ("float", "m", "pos"),
    },
}
ROTOR_SCHEMA = {
    "position": ("vec3", "m", None),
    "spin": ("spin", "-", None),
    "tilt_deg": ("float", "deg", "tilt"),
}


@dataclass(frozen=True)
class Rotor:
    """One rotor: position from the CG [m, body], spin direction (+1/-1), axis tilt [deg],
    and the derived motor frame ``R_m`` (3x3, columns = motor x, y, z axes in body)."""
    position: np.ndarray
    spin: int
    tilt_deg: float
    R_m: np.ndarray

    @property
    def axis(self) -> np.ndarray:
        """Unit rotor axis (thrust direction) in body axes."""
        return self.R_m[:, 0]


def _motor_frame(position, tilt_deg) -> np.ndarray:
    """Motor frame whose x axis is e_x tilted by ``tilt_deg`` toward t = unit(e_x x r)."""
    ex = np.array([1.0, 0.0, 0.0])
    t = np.cross(ex, position)
    nt = np.linalg.norm(t)
    if nt < 1e-9:  # rotor on the x axis: tilt about body y by convention
        t = np.array([0.0, 0.0, 1.0])
    else:
        t = t / nt
    d = math.radians(tilt_deg)
    x_m = math.cos(d) * ex + math.sin(d) * t
    y_m = -math.sin(d) * ex + math.cos(d) * t
    z_m = np.cross(x_m, y_m)
    return np.column_stack([x_m, y_m, z_m])


@dataclass(frozen=True)
class Vehicle:
    """All physical parameters of a tail-sitter, in SI units (see the TOML file for sources).

    Use :meth:`replace` (validated) for variants.  Built by :func:`load_vehicle`.

    Parameters
    ----------
    name, description : str
        From the file's ``[meta]``.
    air_density : float
        rho [kg/m^3].
    gravity : float
        g [m/s^2].
    mass : float
        m [kg].
    inertia : ndarray, shape (3, 3)
        Inertia tensor about the CG, body axes, symmetric positive definite [kg m^2].
    propeller_table : str
        Propeller table: a name in ``data/propellers/`` or a path.
    prop_diameter : float
        Propeller diameter [m].
    rotor_inertia : float
        Rotor and propeller inertia about the spin axis [kg m^2].
    blade_area : float
        Total blade surface of one propeller [m^2] (H-force, paper eq. 19).
    back_emf_constant : float
        K_v [V s/rad].
    torque_constant : float
        K_t [N m/A].
    resistance : float
        Armature resistance R_a [ohm].
    inductance : float
        Armature inductance L_a [H].
    damping : float
        Viscous motor damping b [N m s/rad].
    battery_voltage : float
        V_b [V].
    aero_table : str
        Airframe table: a name in ``data/aero/`` or a path.
    reference_area : float
        Wing reference area S [m^2].
    mean_chord : float
        Mean aerodynamic chord [m].
    span : float
        Wing span [m].
    rotors : tuple of Rotor
        Position, tilt and spin of each rotor (their number is the vehicle's rotor count).
    sources : dict
        Source of each parameter, as the file gives it.
    path : str or None
        The file it was loaded from.
    """
    name: str
    description: str
    air_density: float          # [kg/m^3]
    gravity: float              # [m/s^2]
    mass: float                 # [kg]
    inertia: np.ndarray         # [kg m^2], 3x3 symmetric positive definite, body axes
    propeller_table: str        # name in data/propellers/ or a path
    prop_diameter: float        # [m]
    rotor_inertia: float        # [kg m^2] rotor + propeller about its axis
    blade_area: float           # [m^2] total blade surface of one propeller (H-force, eq. 19)
    back_emf_constant: float    # K_v [V s/rad]
    torque_constant: float      # K_t [N m/A]
    resistance: float           # R_a [ohm]
    inductance: float           # L_a [H]
    damping: float              # b [N m s/rad]
    battery_voltage: float      # V_b [V]
    aero_table: str             # name in data/aero/ or a path
    reference_area: float       # S [m^2]
    mean_chord: float           # cbar [m]
    span: float                 # b [m]
    rotors: tuple[Rotor, ...]
    sources: dict = field(default_factory=dict, compare=False, repr=False)
    path: str | None = field(default=None, compare=False)

    @property
    def weight(self) -> float:
        """m g [N]."""
        return self.mass * self.gravity

    @property
    def n_rotors(self) -> int:
        """Number of rotors."""
        return len(self.rotors)

    def replace(self, **changes) -> Vehicle:
        """A copy with some fields changed (validated like a file)."""
        v = dataclasses.replace(self, **changes)
        _validate_numbers(v)
        return v


def default_vehicle_path() -> Path:
    """Path of the built-in default vehicle file (the paper's vehicle)."""
    return data_dir() / "vehicles" / "zhang2017.toml"


def _err(field_name, reason):
    return ValueError(f"vehicle field '{field_name}': {reason}")


def _parse_param(fq, raw, kind, unit, constraint):
    if not isinstance(raw, dict):
        raise _err(fq, f"must be a table {{ value = ..., unit = \"{unit}\", source = \"...\" }}, got {type(raw).__name__}")
    extra = set(raw) - {"value", "unit", "source"}
    if extra:
        raise _err(fq, f"unknown key(s) {sorted(extra)}; allowed: value, unit, source")
    for k in ("value", "unit"):
        if k not in raw:
            raise _err(fq, f"missing '{k}'")
    if raw["unit"] != unit:
        raise _err(fq, f"unit must be '{unit}', got '{raw['unit']}'")
    v = raw["value"]
    if kind == "str":
        if not isinstance(v, str) or not v:
            raise _err(fq, f"must be a non-empty string, got {v!r}")
        return v
    if kind == "spin":
        if isinstance(v, bool) or v not in (1, -1):
            raise _err(fq, f"must be +1 or -1, got {v!r}")
        return int(v)
    if kind == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _err(fq, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise _err(fq, f"must be finite, got {v}")
        if constraint == "pos" and not v > 0:
            raise _err(fq, f"must be positive, got {v}")
        if constraint == "nonneg" and v < 0:
            raise _err(fq, f"must be non-negative, got {v}")
        if constraint == "tilt" and abs(v) >= 45:
            raise _err(fq, f"must lie in (-45, 45) deg, got {v}")
        return v
    shape = (3,) if kind == "vec3" else (3, 3)
    try:
        arr = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise _err(fq, f"must be numeric with shape {shape}, got {v!r}") from None
    if arr.shape != shape:
        raise _err(fq, f"must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise _err(fq, "contains NaN or infinite entries")
    if constraint == "spd":
        if not np.allclose(arr, arr.T, atol=1e-12):
            raise _err(fq, "must be symmetric")
        ev = np.linalg.eigvalsh(arr)
        if ev.min() <= 0:
            raise _err(fq, f"must be positive definite, eigenvalues {ev.tolist()}")
        d = np.sort(ev)
        if d[2] > d[0] + d[1] + 1e-12:
            raise _err(fq, f"principal moments {d.tolist()} violate the triangle inequality of a real body")
    return arr


def _validate_numbers(v: Vehicle):
    for name in ("air_density", "gravity", "mass", "prop_diameter", "rotor_inertia", "blade_area",
                 "back_emf_constant", "torque_constant", "resistance", "inductance", "damping",
                 "battery_voltage", "reference_area", "mean_chord", "span"):
        x = getattr(v, name)
        if not isinstance(x, (int, float)) or not math.isfinite(x):
            raise _err(name, f"must be a finite number, got {x!r}")
        if name not in ("air_density", "damping") and x <= 0:
            raise _err(name, f"must be positive, got {x}")
        if x < 0:
            raise _err(name, f"must be non-negative, got {x}")
    I = np.asarray(v.inertia, dtype=float)
    if I.shape != (3, 3) or not np.all(np.isfinite(I)) or np.linalg.eigvalsh(0.5 * (I + I.T)).min() <= 0:
        raise _err("inertia", "must be a finite 3x3 symmetric positive definite matrix")


_FIELD_MAP = {  # (section, key) -> Vehicle attribute
    ("environment", "air_density"): "air_density", ("environment", "gravity"): "gravity",
    ("body", "mass"): "mass", ("body", "inertia"): "inertia",
    ("propeller", "table"): "propeller_table", ("propeller", "diameter"): "prop_diameter",
    ("propeller", "rotor_inertia"): "rotor_inertia", ("propeller", "blade_area"): "blade_area",
    ("motor", "back_emf_constant"): "back_emf_constant", ("motor", "torque_constant"): "torque_constant",
    ("motor", "resistance"): "resistance", ("motor", "inductance"): "inductance",
    ("motor", "damping"): "damping", ("battery", "voltage"): "battery_voltage",
    ("airframe", "aero_table"): "aero_table", ("airframe", "reference_area"): "reference_area",
    ("airframe", "mean_chord"): "mean_chord", ("airframe", "span"): "span",
}


def vehicle_from_dict(doc: dict, path: str | None = None) -> Vehicle:
    """Build and validate a :class:`Vehicle` from a parsed TOML document."""
    allowed = set(SCHEMA) | {"meta", "rotor"}
    unknown = set(doc) - allowed
    if unknown:
        raise _err(sorted(unknown)[0], f"unknown section; allowed: {sorted(allowed)}")
    meta = doc.get("meta", {})
    if not isinstance(meta, dict) or not isinstance(meta.get("name", ""), str):
        raise _err("meta.name", "must be a string")
    kw, sources = {}, {}
    for sec, fields in SCHEMA.items():
        if sec not in doc:
            raise _err(sec, "missing section")
        body = doc[sec]
        if not isinstance(body, dict):
            raise _err(sec, "must be a table")
        for k in body:
            if k not in fields:
                raise _err(f"{sec}.{k}", f"unknown field; allowed: {sorted(fields)}")
        for k, (kind, unit, cons) in fields.items():
            fq = f"{sec}.{k}"
            if k not in body:
                raise _err(fq, "missing")
            kw[_FIELD_MAP[(sec, k)]] = _parse_param(fq, body[k], kind, unit, cons)
            sources[fq] = body[k].get("source", "")
    rotors_raw = doc.get("rotor")
    n_raw = len(rotors_raw) if isinstance(rotors_raw, list) else 0
    if n_raw < 1:
        raise _err("rotor", f"need one [[rotor]] table per rotor, got {n_raw}")
    rotors = []
    for i, r in enumerate(rotors_raw):
        for k in r:
            if k not in ROTOR_SCHEMA:
                raise _err(f"rotor[{i}].{k}", f"unknown field; allowed: {sorted(ROTOR_SCHEMA)}")
        vals = {}
        for k, (kind, unit, cons) in ROTOR_SCHEMA.items():
            fq = f"rotor[{i}].{k}"
            if k not in r:
                raise _err(fq, "missing")
            vals[k] = _parse_param(fq, r[k], kind, unit, cons)
            sources[fq] = r[k].get("source", "")
        rotors.append(Rotor(position=vals["position"], spin=vals["spin"], tilt_deg=vals["tilt_deg"],
                            R_m=_motor_frame(vals["position"], vals["tilt_deg"])))
    if sum(r.spin for r in rotors) != 0:
        raise _err("rotor.spin", "two rotors must spin each way (spins must sum to zero)")
    v = Vehicle(name=meta.get("name", "unnamed"), description=meta.get("description", ""),
                rotors=tuple(rotors), sources=sources, path=path, **kw)
    _validate_numbers(v)
    return v


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load a vehicle file (TOML); ``None`` loads the built-in default (the paper's vehicle).

    Parameters
    ----------
    path : str or Path, optional
        The TOML file.  Default: ``data/vehicles/zhang2017.toml``.

    Returns
    -------
    Vehicle

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If a field is missing, unknown, of the wrong type or unit, non-finite, or physically
        impossible (non-positive mass, inertia not positive definite, ...).  The message names
        the field.
    """
    p = Path(path) if path is not None else default_vehicle_path()
    if not p.is_file():
        raise FileNotFoundError(f"vehicle file not found: {p}")
    try:
        doc = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"vehicle file {p}: not valid TOML ({e})") from None
    return vehicle_from_dict(doc, path=str(p))
