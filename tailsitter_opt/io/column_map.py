"""A user's own log: a column map (TOML) that reads a MATLAB ``.mat`` file or a CSV file with any
column names, units and frames into the project's flight-log format.

>>> from tailsitter_opt.io.column_map import read_mapped
>>> log = read_mapped("flight_042.mat", "mocap.toml")            # doctest: +SKIP

The map declares where each signal is, its unit, and the frames; :func:`read_mapped` converts
to the flight-log format (:mod:`tailsitter_opt.io.flightlog`: SI, radians, NED earth frame,
the project's body frame, body-to-earth quaternion scalar first, duties 0..1) and validates the
result as :func:`~tailsitter_opt.io.flightlog.read_log` does, kinematic checks included
(:mod:`tailsitter_opt.io.kinematics`), so a map that contradicts the data (degrees declared as
radians, ENU declared as NED, millimetres as metres) is refused naming the likely mistake.

A complete map (every table and key; ``#`` comments say what else a key may hold)::

    # mocap.toml: column map of flight_042.mat (motion capture + PWM at 100 Hz)
    [source]
    variable = "data"          # .mat: the struct holding the signals ("a.b" for a nested one);
                               # leave out for plain arrays at the top level of the file
    n_rotors = 4               # optional: checked against the motors' columns

    [time]
    column = "t"               # a time column; or instead: rate = 100.0 [Hz] (and start = 0.0 [s])
    unit = "ms"                # s | ms | us

    [earth]
    frame = "ENU"              # NED | ENU: position, velocity and the attitude's earth side

    [body]
    frame = "FLU"              # FRD | FLU: body rates and the attitude's body side
    axes = "nose"              # nose: x along the thrust axis (the project's body frame, up in
                               # hover); multicopter: x out of the belly, z down the thrust axis
                               # in hover (how PX4 logs a tail-sitter), converted like the ULog import

    [position]
    columns = ["x", "y", "z"]  # three columns, or one (N, 3) array: columns = "pos"; an
                               # element "pos[2]" is column 2 (from 0) of the array pos
    unit = "mm"                # m | cm | mm

    [velocity]
    columns = ["vx", "vy", "vz"]
    unit = "m/s"               # m/s | cm/s | mm/s

    [attitude]
    euler = ["yaw", "roll", "pitch"]   # the angles in the order of `sequence`
    sequence = "ZXY"           # scipy.spatial.transform.Rotation.from_euler: upper case =
                               # intrinsic (rotating axes), lower case = extrinsic (fixed axes)
    unit = "deg"               # deg | rad
    # or instead of euler/sequence/unit:
    # quaternion = ["qw", "qx", "qy", "qz"]   # four columns or one (N, 4) array, stored order
    # scalar = "first"         # first | last: where the scalar part sits in that order
    rotation = "body_to_earth" # body_to_earth | earth_to_body: what the angles rotate

    [rates]
    columns = ["p", "q", "r"]  # body rates about the [body] frame's x, y, z
    unit = "deg/s"             # rad/s | deg/s

    [motors]
    columns = ["pwm1", "pwm2", "pwm3", "pwm4"]  # in the vehicle file's rotor order
    unit = "us"                # us | normalised (0..1) | percent
    range_us = [1000, 2000]    # us: the pulse of duty 0 and of duty 1 (below: 0, e.g. disarmed)

    [rotor_speed]              # optional: without it the rotor speeds are unavailable (estimated)
    columns = ["rpm1", "rpm2", "rpm3", "rpm4"]
    unit = "rpm"               # rad/s | rpm

    [columns]                  # optional: more flight-log columns, taken as they are (SI units)
    battery_voltage = "vbat"   # flight-log column = the file's column

Frames.  With ``C_E`` the earth frame to NED (ENU: ``(n, e, d) = (y, x, -z)``) and ``C_B`` the
body frame to FRD (FLU: ``(x, -y, -z)``): ``p_NED = C_E p``, ``v_NED = C_E v``,
``omega = C_B omega_user`` and ``R = C_E R_user C_B^T`` (body to earth); with ``axes =
"multicopter"`` then ``R_pkg = R A`` and ``omega_pkg = A^T omega``
(:data:`tailsitter_opt.io.px4.MC_TO_PKG`).  The rotor speeds are taken as magnitudes.

Errors are one line: a table, key, unit or frame the map lacks or misspells is named with the
map's file; a column the file lacks is named with the file and the map key that asked for it.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import numpy as np

import tailsitter_opt.model.attitude as att
from tailsitter_opt.io import px4
from tailsitter_opt.io.flightlog import FlightLog, motor_speed_limit, read_csv_columns, validate

__all__ = ["read_mapped", "load_map", "check_map", "EARTH_TO_NED", "BODY_TO_FRD"]

#: v_NED = EARTH_TO_NED[frame] @ v
EARTH_TO_NED = {"NED": np.eye(3), "ENU": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])}
#: v_FRD = BODY_TO_FRD[frame] @ v
BODY_TO_FRD = {"FRD": np.eye(3), "FLU": np.diag([1.0, -1.0, -1.0])}

_LENGTH = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_SPEED = {"m/s": 1.0, "cm/s": 0.01, "mm/s": 0.001}
_ANGLE = {"rad": 1.0, "deg": math.pi / 180}
_RATE = {"rad/s": 1.0, "deg/s": math.pi / 180}
_TIME = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_ROTOR = {"rad/s": 1.0, "rpm": 2 * math.pi / 60}
_MOTOR = ("us", "normalised", "percent")

#: table -> (required, known keys)
_TABLES = {"source": (False, ("variable", "n_rotors")), "time": (True, ("column", "unit", "rate", "start")),
           "earth": (True, ("frame",)), "body": (True, ("frame", "axes")),
           "position": (True, ("columns", "unit")), "velocity": (True, ("columns", "unit")),
           "attitude": (True, ("euler", "sequence", "unit", "quaternion", "scalar", "rotation")),
           "rates": (True, ("columns", "unit")), "motors": (True, ("columns", "unit", "range_us")),
           "rotor_speed": (False, ("columns", "unit")), "columns": (False, None)}


# ============================================================================ the map
def load_map(path) -> dict:
    """Read and check a column map (TOML); returns its tables (defaults filled in).  ``ValueError``
    (one line, naming the map file and the table or key) for a missing table, an unknown key, unit
    or frame."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"column map not found: {path}")
    try:
        m = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a valid TOML column map ({str(e).splitlines()[0]})") from None
    return check_map(m, path)


def check_map(m: dict, path="the column map") -> dict:
    """Check a column map's tables (as :func:`load_map` does); returns a copy with the defaults filled in."""
    m = {k: (dict(v) if isinstance(v, dict) else v) for k, v in m.items()}
    _check_tables(m, path)
    _choice(m, path, "earth", "frame", EARTH_TO_NED)
    _choice(m, path, "body", "frame", BODY_TO_FRD)
    _choice(m, path, "body", "axes", ("nose", "multicopter"), default="nose")
    _check_time(m, path)
    _choice(m, path, "position", "unit", _LENGTH, default="m")
    _choice(m, path, "velocity", "unit", _SPEED, default="m/s")
    _choice(m, path, "rates", "unit", _RATE, default="rad/s")
    _check_attitude(m, path)
    _check_motors(m, path)
    if "rotor_speed" in m:
        _choice(m, path, "rotor_speed", "unit", _ROTOR)
    for k, v in (m.get("columns") or {}).items():
        if not isinstance(v, str):
            raise ValueError(f"{path}: [columns] {k} must name one of the file's columns (a string), got {v!r}")
    return m


def _check_tables(m, path):
    unknown = sorted(set(m) - set(_TABLES))
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {unknown}; a column map has {list(_TABLES)}")
    for name, (req, keys) in _TABLES.items():
        if name not in m:
            if req:
                raise ValueError(f"{path}: no [{name}] table; the map must give the time base, the earth and body "
                                 f"frames, position, velocity, attitude, rates and motors")
            continue
        if not isinstance(m[name], dict):
            raise ValueError(f"{path}: '{name}' must be a table ([{name}])")
        if keys is not None:
            bad = sorted(set(m[name]) - set(keys))
            if bad:
                raise ValueError(f"{path}: [{name}] has unknown key(s) {bad}; known: {', '.join(keys)}")


def _one_of(table, path, name, a, b):
    """Refuse a table ``[name]`` that has both or neither of the keys ``a[0]`` and ``b[0]``."""
    if (a[0] in table) == (b[0] in table):
        raise ValueError(f"{path}: [{name}] needs either {a[0]} ({a[1]}) or {b[0]} ({b[1]}), not "
                         f"{'both' if a[0] in table else 'neither'}")


def _check_time(m, path):
    tm = m["time"]
    _one_of(tm, path, "time", ("column", "a time column"), ("rate", "in Hz"))
    if "column" in tm:
        _choice(m, path, "time", "unit", _TIME, default="s")
        return
    r = tm["rate"]
    if not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
        raise ValueError(f"{path}: [time] rate must be a positive number [Hz], got {r!r}")


def _check_attitude(m, path):
    at = m["attitude"]
    _one_of(at, path, "attitude", ("euler", "with sequence and unit"), ("quaternion", "with scalar"))
    _choice(m, path, "attitude", "rotation", ("body_to_earth", "earth_to_body"), default="body_to_earth")
    if "euler" in at:
        seq = at.get("sequence")
        if not (isinstance(seq, str) and re.fullmatch(r"[XYZ]{3}|[xyz]{3}", seq) and seq[0] != seq[1] != seq[2]):
            raise ValueError(f"{path}: [attitude] sequence must be three axes, all upper case (intrinsic) or all "
                             f"lower case (extrinsic), no axis twice in a row (e.g. 'ZYX'), got {seq!r}")
        _choice(m, path, "attitude", "unit", _ANGLE)
        bad = sorted(set(at) & {"scalar"})
    else:
        _choice(m, path, "attitude", "scalar", ("first", "last"))
        bad = sorted(set(at) & {"sequence", "unit"})
    if bad:
        raise ValueError(f"{path}: [attitude] {bad} do not go with {'euler' if 'euler' in at else 'quaternion'}")


def _check_motors(m, path):
    _choice(m, path, "motors", "unit", _MOTOR)
    if m["motors"]["unit"] == "us":
        rg = m["motors"].get("range_us")
        if not (isinstance(rg, list) and len(rg) == 2 and all(isinstance(v, (int, float)) for v in rg)
                and rg[1] > rg[0]):
            raise ValueError(f"{path}: [motors] unit 'us' needs range_us = [pulse of duty 0, pulse of duty 1] "
                             f"(e.g. [1000, 2000]), got {rg!r}")


def _choice(m, path, table, key, options, default=None):
    v = m[table].get(key, default)
    if v is None:
        raise ValueError(f"{path}: [{table}] needs {key} (one of {', '.join(options)})")
    if v not in options:
        raise ValueError(f"{path}: [{table}] {key} {v!r} is not one of {', '.join(options)}")
    m[table][key] = v


# ============================================================================ the file's signals
class _Source:
    """The file's named arrays (``.mat``: variables or a struct's fields; CSV: its columns)."""

    def __init__(self, path: Path, variable):
        self.path = path
        if path.suffix.lower() == ".mat":
            self.arrays = _mat_arrays(path, variable)
        else:
            if variable is not None:
                raise ValueError(f"{path}: [source] variable is for .mat files; a CSV file's columns are named "
                                 f"by its header")
            self.arrays = read_csv_columns(path, "log (read through a column map)")

    def get(self, spec: str, where: str, n: int | None = None) -> np.ndarray:
        """Column ``spec`` (``name`` or ``name[k]``) as (N,) or an (N, k) array for a bare name."""
        mt = re.fullmatch(r"\s*([^\[\]]+?)\s*(?:\[\s*(\d+)\s*\])?\s*", str(spec))
        if mt is None:
            raise ValueError(f"{where}: {spec!r} is not a column name (name or name[k])")
        name, idx = mt.group(1), mt.group(2)
        if name not in self.arrays:
            have = sorted(self.arrays)
            listed = ", ".join(have[:20]) + (", ..." if len(have) > 20 else "")
            raise ValueError(f"{self.path}: no column {name!r} ({where}); it has {listed}")
        a = self.arrays[name]
        if a.ndim == 2 and n is not None and a.shape[0] != n and a.shape[1] == n:
            a = a.T
        if idx is not None:
            if a.ndim != 2 or int(idx) >= a.shape[1]:
                raise ValueError(f"{self.path}: {spec!r} ({where}): {name!r} has shape {a.shape}, no column {idx}")
            a = a[:, int(idx)]
        return a

    def columns(self, spec, k: int, where: str, n: int | None = None) -> np.ndarray:
        """``k`` columns (a list of ``k`` specs, or one (N, k) array) as (N, k)."""
        if isinstance(spec, str):
            a = self.get(spec, where, n)
            if a.ndim == 2 and a.shape[1] != k and a.shape[0] == k:
                a = a.T
            if a.ndim != 2 or a.shape[1] != k:
                raise ValueError(f"{self.path}: {spec!r} ({where}) has shape {a.shape}; give {k} columns "
                                 f"(a list of {k} names or one (N, {k}) array)")
            return np.asarray(a, float)
        if not (isinstance(spec, list) and len(spec) == k):
            raise ValueError(f"{where}: give {k} columns (a list of {k} names or one (N, {k}) array), got {spec!r}")
        cols = [self.get(s, where, n) for s in spec]
        for s, c in zip(spec, cols):
            if c.ndim != 1:
                raise ValueError(f"{self.path}: {s!r} ({where}) has shape {c.shape}, not one column; pick one "
                                 f"with {s}[k]")
        return np.column_stack([np.asarray(c, float) for c in cols])


def _mat_arrays(path: Path, variable) -> dict:
    """Numeric arrays of a MATLAB file: top-level variables, or the fields of struct ``variable``
    (``a.b``: field ``b`` of struct ``a``).  Vectors become (N,), matrices stay 2-D."""
    from scipy.io import loadmat
    if not path.is_file():
        raise FileNotFoundError(f"log not found: {path}")
    try:
        m = loadmat(path, squeeze_me=True, struct_as_record=False)
    except (ValueError, TypeError, OSError, NotImplementedError) as e:
        raise ValueError(f"{path}: not a readable MATLAB file ({e}); MATLAB 5 to 7.2 files are read "
                         f"(save -v7 in MATLAB)") from None
    top = {k: v for k, v in m.items() if not k.startswith("__")}
    if variable is None:
        src, label = top, "the file"
    else:
        cur, label = top, "the file"
        for part in str(variable).split("."):
            names = cur if isinstance(cur, dict) else {f: getattr(cur, f) for f in cur._fieldnames}
            if part not in names or not hasattr(names[part], "_fieldnames"):
                structs = sorted(k for k, v in names.items() if hasattr(v, "_fieldnames"))
                raise ValueError(f"{path}: no struct {part!r} in {label} ([source] variable {variable!r}); "
                                 f"structs there: {structs or 'none'}")
            cur, label = names[part], f"struct {part!r}"
        src = {f: getattr(cur, f) for f in cur._fieldnames}
    out = {}
    for k, v in src.items():
        a = np.asarray(v)
        if a.dtype.kind in "fiub" and a.ndim in (1, 2) and a.size > 1:
            out[k] = a.astype(float)
    if not out:
        raise ValueError(f"{path}: no numeric array in {label}" +
                         ("; the signals sit in a struct: name it in [source] variable" if variable is None and
                          any(hasattr(v, "_fieldnames") for v in top.values()) else ""))
    return out


# ============================================================================ conversion
def _continuous(q):
    q = np.array(q, float)
    s = np.sign(np.einsum("ij,ij->i", q[1:], q[:-1]))
    s[s == 0] = 1.0
    q[1:] *= np.cumprod(s)[:, None]
    return q


def _attitude(src, m, n, mp):
    """Body-to-earth rotation matrices (N, 3, 3) in the map's earth and body frames."""
    from scipy.spatial.transform import Rotation
    at = m["attitude"]
    if "euler" in at:
        a = src.columns(at["euler"], 3, f"attitude.euler in {mp}", n) * _ANGLE[at["unit"]]
        R = Rotation.from_euler(at["sequence"], a).as_matrix()
    else:
        q = src.columns(at["quaternion"], 4, f"attitude.quaternion in {mp}", n)
        if at["scalar"] == "first":
            q = q[:, [1, 2, 3, 0]]
        qn = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero(~np.isfinite(qn) | (np.abs(qn - 1) > 0.1))
        if bad.size:
            raise ValueError(f"{src.path}: attitude.quaternion {at['quaternion']!r} is not a unit quaternion at row "
                             f"{bad[0]} (norm {qn[bad[0]]:.3g})")
        R = Rotation.from_quat(q / qn[:, None]).as_matrix()
    if at["rotation"] == "earth_to_body":
        R = np.transpose(R, (0, 2, 1))
    return R


def _time(src, m, n, mp):
    tm = m["time"]
    if "column" in tm:
        return src.get(tm["column"], f"time.column in {mp}").astype(float).ravel() * _TIME[tm["unit"]]
    return float(tm.get("start", 0.0)) + np.arange(n) / float(tm["rate"])


def _motors(src, m, n, mp):
    mo = m["motors"]
    spec = mo["columns"]
    k = len(spec) if isinstance(spec, list) else None
    if k is None:
        a = src.get(spec, f"motors.columns in {mp}", n)
        k = 1 if a.ndim == 1 else a.shape[1]
    U = src.columns(spec, k, f"motors.columns in {mp}", n)
    note = None
    if mo["unit"] == "us":
        lo, hi = (float(v) for v in mo["range_us"])
        D = (U - lo) / (hi - lo)
        over = float(np.max(D)) if D.size else 0.0
        if over > 1 + 1e-6:
            raise ValueError(f"{src.path}: motors.columns reach {lo + over * (hi - lo):.4g} us, above range_us "
                             f"[{lo:g}, {hi:g}] in {mp}: widen range_us to the ESC's calibrated range")
        below = int(np.count_nonzero(D < 0))
        if below:
            note = f"{below} motor sample(s) below {lo:g} us (e.g. disarmed) read as duty 0"
        U = np.clip(D, 0.0, 1.0)
    elif mo["unit"] == "percent":
        U = U / 100.0
    return U, note


def _columns(src, m, mp, n, P, V, q, W, U):
    """The flight-log columns, and the rotor speeds listed as unavailable when the map gives none."""
    cols = {}
    for block, names in ((P, ("p_n", "p_e", "p_d")), (V, ("v_n", "v_e", "v_d")), (q, ("q_w", "q_x", "q_y", "q_z")),
                         (W, ("omega_x", "omega_y", "omega_z"))):
        for j, c in enumerate(names):
            cols[c] = block[:, j]
    nr = U.shape[1]
    unavailable = []
    if "rotor_speed" in m:
        S = np.abs(src.columns(m["rotor_speed"]["columns"], nr, f"rotor_speed.columns in {mp}", n))
        S = S * _ROTOR[m["rotor_speed"]["unit"]]
        for i in range(nr):
            cols[f"sigma_{i + 1}"] = S[:, i]
    else:
        unavailable = [f"sigma_{i + 1}" for i in range(nr)]
    for i in range(nr):
        cols[f"pwm_{i + 1}"] = U[:, i]
    for name, spec in (m.get("columns") or {}).items():
        if name in cols:
            raise ValueError(f"{mp}: [columns] {name} is already given by the map's signal tables")
        cols[name] = np.asarray(src.get(spec, f"[columns] {name} in {mp}", n), float).ravel()
    return cols, unavailable


def read_mapped(path, column_map, vehicle=None) -> FlightLog:
    """Read a ``.mat`` or CSV log through a column map into a validated flight log.

    Parameters
    ----------
    path : str or Path
        The log (``.mat``: MATLAB 5 to 7.2, plain arrays or a struct; anything else: a CSV file
        with one header line).
    column_map : str, Path or dict
        The map (a TOML file, see the module docstring), or its tables as a dict.
    vehicle : Vehicle, optional
        Checks the rotor count and gives the rotor-speed range (as :func:`read_log`).

    Returns
    -------
    FlightLog
        In the project's format; ``meta`` holds the map (``column_map``), the source and the
        rotor speeds as ``unavailable`` when the map gives none.

    Raises
    ------
    ValueError
        One line: the map's missing or misspelt table, key, unit or frame; a column the file
        lacks (with the map key that asked for it); a map that contradicts the data (the
        kinematic checks of :func:`read_log`).
    """
    path = Path(path)
    if isinstance(column_map, dict):
        mp = "the column map"
        m = check_map(column_map)
    else:
        mp = str(column_map)
        m = load_map(column_map)
    src = _Source(path, (m.get("source") or {}).get("variable"))
    # the row count: the time column, else the position
    t = _time(src, m, None, mp) if "column" in m["time"] else None
    n = t.size if t is not None else src.columns(m["position"]["columns"], 3, f"position.columns in {mp}").shape[0]
    if t is None:
        t = _time(src, m, n, mp)
    CE = EARTH_TO_NED[m["earth"]["frame"]]
    CB = BODY_TO_FRD[m["body"]["frame"]]
    P = src.columns(m["position"]["columns"], 3, f"position.columns in {mp}", n) * _LENGTH[m["position"]["unit"]]
    V = src.columns(m["velocity"]["columns"], 3, f"velocity.columns in {mp}", n) * _SPEED[m["velocity"]["unit"]]
    W = src.columns(m["rates"]["columns"], 3, f"rates.columns in {mp}", n) * _RATE[m["rates"]["unit"]]
    R = _attitude(src, m, n, mp)
    U, motor_note = _motors(src, m, n, mp)
    for name, a in (("position", P), ("velocity", V), ("rates", W), ("attitude", R), ("motors", U)):
        if a.shape[0] != n:
            raise ValueError(f"{path}: {name}.columns in {mp} have {a.shape[0]} rows, the time base {n}")
    P, V = P @ CE.T, V @ CE.T
    W = W @ CB.T
    R = CE @ R @ CB.T
    if m["body"]["axes"] == "multicopter":
        R = R @ px4.MC_TO_PKG
        W = W @ px4.MC_TO_PKG
    q = _continuous(att.dcm_to_quat(R))
    nr = U.shape[1]
    want = (m.get("source") or {}).get("n_rotors") or (None if vehicle is None else vehicle.n_rotors)
    if want is not None and int(want) != nr:
        who = "[source] n_rotors" if (m.get("source") or {}).get("n_rotors") else "the vehicle"
        raise ValueError(f"{mp}: [motors] names {nr} column(s), {who} has {int(want)} rotors")
    cols, unavailable = _columns(src, m, mp, n, P, V, q, W, U)
    source = f"{path} (through the column map {Path(mp).name if not isinstance(column_map, dict) else 'given'})"
    gaps = validate(t, cols, source=source, unavailable=tuple(unavailable), reader=True,
                    rotor_limit=None if vehicle is None else motor_speed_limit(vehicle))
    notes = [x for x in (motor_note,) if x]
    meta = {"source": f"{path.name} through the column map", "column_map": m, "column_map_file": mp,
            "unavailable": unavailable, "import_notes": notes}
    return FlightLog(np.asarray(t, float), cols, meta, gaps, str(path))
