"""A user's own log through a column map (:mod:`tailsitter_opt.io.column_map`): MATLAB plain arrays
and CSV with any names, units and frames, checked against scipy's rotations and against the same
flight in the project's CSV."""
import json
import math

import numpy as np
import pytest
from scipy.io import savemat
from scipy.spatial.transform import Rotation

import tailsitter_opt as tso
from tailsitter_opt.diagnosis import validation as selftest
from tailsitter_opt.io.column_map import BODY_TO_FRD, EARTH_TO_NED, load_map, read_mapped
from tailsitter_opt.io.flightlog import read_log, write_log
from tailsitter_opt.model import attitude as att
from tailsitter_opt.model.layout import StateLayout

LAY = StateLayout.for_rotors(4)
#: NED -> ENU and FRD -> FLU as scipy rotations, from their axis definitions (not the module's matrices):
#: ENU is NED turned half a turn about the bisector of north and east; FLU is FRD half a turn about x
NED_TO_ENU = Rotation.from_rotvec(math.pi * np.array([1.0, 1.0, 0.0]) / math.sqrt(2))
FRD_TO_FLU = Rotation.from_rotvec([math.pi, 0.0, 0.0])

MAP = """
[time]
column = "time_ms"
unit = "ms"

[earth]
frame = "ENU"

[body]
frame = "FLU"

[position]
columns = "pos_mm"
unit = "mm"

[velocity]
columns = ["vel[0]", "vel[1]", "vel[2]"]
unit = "m/s"

[attitude]
euler = "eul_deg"
sequence = "ZXY"
unit = "deg"

[rates]
columns = "gyro_dps"
unit = "deg/s"

[motors]
columns = "pwm_us"
unit = "us"
range_us = [1000, 2000]

[rotor_speed]
columns = "rpm"
unit = "rpm"
"""


def _user_arrays(t, cols):
    """The flight as a user's motion-capture file has it: ms, mm, ENU, FLU body, ZXY Euler angles in
    degrees, deg/s, PWM microseconds, rpm; built with scipy from the flight-log columns."""
    R = Rotation.from_matrix(att.quat_to_dcm(np.column_stack([cols[c] for c in ("q_w", "q_x", "q_y", "q_z")])))
    R_user = NED_TO_ENU * R * FRD_TO_FLU.inv()            # FLU body -> ENU
    p = np.column_stack([cols[c] for c in ("p_n", "p_e", "p_d")])
    v = np.column_stack([cols[c] for c in ("v_n", "v_e", "v_d")])
    w = np.column_stack([cols[c] for c in ("omega_x", "omega_y", "omega_z")])
    return {"time_ms": t * 1e3, "pos_mm": NED_TO_ENU.apply(p) * 1e3, "vel": NED_TO_ENU.apply(v),
            "eul_deg": R_user.as_euler("ZXY", degrees=True), "gyro_dps": np.degrees(FRD_TO_FLU.apply(w)),
            "pwm_us": 1000 + 1000 * np.column_stack([cols[f"pwm_{i}"] for i in range(1, 5)]),
            "rpm": np.column_stack([cols[f"sigma_{i}"] for i in range(1, 5)]) * 60 / (2 * math.pi)}


@pytest.fixture(scope="module")
def flight(veh):
    """A noisy 6 s fig11 flight at 100 Hz with a hidden CG offset (self-test magnitudes)."""
    e, p = selftest._truth_effect("cg_offset", veh)
    res = tso.simulate(veh, "fig11", duration=6.0, effects=(e,), p=p, control_rate=100.0, log_rate=100.0,
                       physics_rate=1000.0, jit=False)
    t, c = res.log_columns()
    c = selftest.add_sensor_noise(t, c, np.random.default_rng(4))
    keep = LAY.labels + [f"pwm_{i}" for i in range(1, 5)]
    return t, {k: np.asarray(c[k], float) for k in keep}


def test_frame_matrices_are_scipys_rotations():
    """The module's ENU->NED and FLU->FRD matrices are the inverses of scipy's NED->ENU, FRD->FLU."""
    assert np.allclose(EARTH_TO_NED["ENU"], NED_TO_ENU.inv().as_matrix(), atol=1e-15)
    assert np.allclose(BODY_TO_FRD["FLU"], FRD_TO_FLU.inv().as_matrix(), atol=1e-15)
    assert np.linalg.det(EARTH_TO_NED["ENU"]) == pytest.approx(1.0)


@pytest.mark.parametrize("attitude", [
    {"euler": "eul_deg", "sequence": "ZXY", "unit": "deg"},
    {"euler": ["e_rad[0]", "e_rad[1]", "e_rad[2]"], "sequence": "xyz", "unit": "rad"},
    {"quaternion": "q_last", "scalar": "last"},
    {"quaternion": ["qc[0]", "qc[1]", "qc[2]", "qc[3]"], "scalar": "first", "rotation": "earth_to_body"},
])
def test_enu_flu_log_reads_back_to_the_flight_log(flight, tmp_path, attitude):
    """ENU / FLU / mm / ms / deg / us / rpm arrays built with scipy read back, through the map, to
    the flight-log columns (NED, the project's body frame, SI), for Euler angles of two sequences
    (intrinsic and extrinsic) and quaternions scalar-first and last, body-to-earth or its inverse."""
    t, cols = flight
    a = _user_arrays(t, cols)
    R = Rotation.from_matrix(att.quat_to_dcm(np.column_stack([cols[c] for c in ("q_w", "q_x", "q_y", "q_z")])))
    R_user = NED_TO_ENU * R * FRD_TO_FLU.inv()
    a["e_rad"] = R_user.as_euler("xyz")
    a["q_last"] = R_user.as_quat()                               # scipy: scalar last
    qi = R_user.inv().as_quat()
    a["qc"] = np.column_stack([qi[:, 3], qi[:, :3]])
    savemat(tmp_path / "f.mat", a)
    m = load_map_text(tmp_path, MAP)
    m["attitude"] = dict(attitude, rotation=attitude.get("rotation", "body_to_earth"))
    log = read_mapped(tmp_path / "f.mat", m)
    assert np.allclose(log.t, t, atol=1e-12)
    for c in ("p_n", "p_e", "p_d", "v_n", "v_e", "v_d", "omega_x", "omega_y", "omega_z"):
        assert np.allclose(log[c], cols[c], atol=1e-9), c
    for i in range(1, 5):
        assert np.allclose(log[f"pwm_{i}"], cols[f"pwm_{i}"], atol=1e-12)
        assert np.allclose(log[f"sigma_{i}"], cols[f"sigma_{i}"], atol=1e-9)
    q = log.stack(["q_w", "q_x", "q_y", "q_z"])
    q0 = np.column_stack([cols[c] for c in ("q_w", "q_x", "q_y", "q_z")])
    assert np.allclose(np.abs(np.einsum("ij,ij->i", q, q0)), 1.0, atol=1e-12)     # same attitude (q or -q)


def load_map_text(tmp_path, text, name="map.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_map(p)


def test_mat_log_gives_the_same_diagnosis_as_the_projects_csv(veh, flight, tmp_path):
    """The same flight as MATLAB plain arrays (deg, ENU, FLU, us PWM, mm, ms) through a map and as
    the project's CSV: same verdict, same selected effects, fitted parameters within 1e-6 (the CSV's nine
    significant digits: measured 1.3e-10 m apart)."""
    t, cols = flight
    savemat(tmp_path / "f.mat", _user_arrays(t, cols))
    (tmp_path / "map.toml").write_text(MAP)
    csv = write_log(tmp_path / "f.csv", t, cols)
    cands = ["cg_offset", "rotor_scale"]
    d_mat = tso.diagnose(read_mapped(tmp_path / "f.mat", tmp_path / "map.toml", vehicle=veh), veh, cands,
                         rollouts=False)
    d_csv = tso.diagnose(read_log(csv, vehicle=veh), veh, cands, rollouts=False)
    print("\n.mat through the map:", d_mat.verdict, "| CSV:", d_csv.verdict)
    assert d_mat.significant and "cg_offset" in d_mat.winner, d_mat.summary()      # the hidden effect is found
    assert d_mat.verdict_kind == d_csv.verdict_kind and d_mat.winner == d_csv.winner
    assert [e["effect"] for e in d_mat.explained_by] == [e["effect"] for e in d_csv.explained_by]
    pm = {q["name"]: q["value"] for q in d_mat.ranking[0].parameters}
    pc = {q["name"]: q["value"] for q in d_csv.ranking[0].parameters}
    assert d_mat.ranking[0].effects == d_csv.ranking[0].effects and pm.keys() == pc.keys()
    for k in pm:
        assert pm[k] == pytest.approx(pc[k], rel=1e-6, abs=1e-9), (k, pm[k], pc[k])
    print("largest parameter difference:", max(abs(pm[k] - pc[k]) for k in pm), {k: round(v, 5) for k, v in pm.items()})


def test_missing_signal_and_contradicting_map_are_named(flight, tmp_path):
    t, cols = flight
    a = _user_arrays(t, cols)
    savemat(tmp_path / "f.mat", a)
    with pytest.raises(ValueError, match=r"no \[velocity\] table") as e:
        read_mapped(tmp_path / "f.mat", _write(tmp_path, MAP.replace(
            '[velocity]\ncolumns = ["vel[0]", "vel[1]", "vel[2]"]\nunit = "m/s"\n', "")))
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=r"no column 'gyro' \(rates.columns in .*\.toml\)") as e:
        read_mapped(tmp_path / "f.mat", _write(tmp_path, MAP.replace('"gyro_dps"', '"gyro"')))
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=r"\[position\] unit 'km' is not one of m, cm, mm"):
        read_mapped(tmp_path / "f.mat", _write(tmp_path, MAP.replace('unit = "mm"', 'unit = "km"')))
    with pytest.raises(ValueError, match=r"\[attitude\] has unknown key\(s\) \['order'\]"):
        read_mapped(tmp_path / "f.mat", _write(tmp_path, MAP.replace("sequence =", "order =")))
    # a map that contradicts the data: millimetres declared as metres, deg/s declared as rad/s
    with pytest.raises(ValueError, match="millimetres") as e:
        read_mapped(tmp_path / "f.mat", _write(tmp_path, MAP.replace('unit = "mm"', 'unit = "m"')))
    assert "\n" not in str(e.value) and "column map" in str(e.value)
    with pytest.raises(ValueError, match="deg"):
        read_mapped(tmp_path / "f.mat", _write(tmp_path, MAP.replace('unit = "deg/s"', 'unit = "rad/s"')))
    # a struct of fields: named in [source] variable
    savemat(tmp_path / "s.mat", {"mocap": a})
    log = read_mapped(tmp_path / "s.mat", _write(tmp_path, '[source]\nvariable = "mocap"\n' + MAP))
    assert np.allclose(log["p_d"], cols["p_d"], atol=1e-9)
    with pytest.raises(ValueError, match="name it in \\[source\\] variable"):
        read_mapped(tmp_path / "s.mat", _write(tmp_path, MAP))


def _write(tmp_path, text):
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


def test_cli_import_log_and_diagnose_with_a_map(flight, tmp_path, capsys):
    """import-log writes the project's CSV + sidecar (the same columns as read_mapped), never over an
    input; a CSV with other column names reads too; diagnose --map refuses a missing signal in one line."""
    from tailsitter_opt.cli import main
    t, cols = flight
    a = _user_arrays(t, cols)
    savemat(tmp_path / "f.mat", a)
    mp = tmp_path / "map.toml"
    mp.write_text(MAP)
    out = tmp_path / "flight.csv"
    assert main(["import-log", str(tmp_path / "f.mat"), "--map", str(mp), "--out", str(out)]) == 0
    back = read_log(out)
    ref = read_mapped(tmp_path / "f.mat", mp)
    assert set(back.columns) == set(ref.columns)
    assert np.allclose(back["q_x"], ref["q_x"], atol=1e-8) and np.allclose(back["p_n"], ref["p_n"], atol=1e-6)
    assert json.loads(out.with_suffix(".json").read_text())["column_map"]["earth"]["frame"] == "ENU"
    capsys.readouterr()
    assert main(["import-log", str(tmp_path / "f.mat"), "--map", str(mp), "--out", str(mp.with_suffix(".csv")),
                 "--force"]) == 0       # beside the map: fine
    assert main(["import-log", str(tmp_path / "f.mat"), "--map", str(mp), "--out", str(out)]) == 2   # exists
    # a CSV of any column names: the same flight
    names = {"time_ms": a["time_ms"], **{f"P{j}": a["pos_mm"][:, j] for j in range(3)},
             **{f"V{j}": a["vel"][:, j] for j in range(3)}, **{f"E{j}": a["eul_deg"][:, j] for j in range(3)},
             **{f"G{j}": a["gyro_dps"][:, j] for j in range(3)}, **{f"M{j}": a["pwm_us"][:, j] for j in range(4)}}
    hdr = ",".join(names)
    np.savetxt(tmp_path / "user.csv", np.column_stack(list(names.values())), delimiter=",", header=hdr,
               comments="", fmt="%.12g")
    cmap = (MAP.replace('"pos_mm"', '["P0", "P1", "P2"]')
            .replace('["vel[0]", "vel[1]", "vel[2]"]', '["V0", "V1", "V2"]')
            .replace('"eul_deg"', '["E0", "E1", "E2"]').replace('"gyro_dps"', '["G0", "G1", "G2"]')
            .replace('"pwm_us"', '["M0", "M1", "M2", "M3"]').split("[rotor_speed]")[0])
    (tmp_path / "csv_map.toml").write_text(cmap)
    lc = read_mapped(tmp_path / "user.csv", tmp_path / "csv_map.toml")
    before = (tmp_path / "user.csv").read_bytes()
    capsys.readouterr()
    assert main(["import-log", str(tmp_path / "user.csv"), "--map", str(tmp_path / "csv_map.toml"), "--out",
                 str(tmp_path / "user.csv"), "--force"]) == 2          # the input is never an output
    assert "an input is never overwritten" in capsys.readouterr().err
    assert (tmp_path / "user.csv").read_bytes() == before
    assert np.allclose(lc["v_d"], cols["v_d"], atol=1e-9) and lc.unavailable == [f"sigma_{i}" for i in range(1, 5)]
    capsys.readouterr()
    code = main(["diagnose", str(tmp_path / "user.csv"), "--map", str(_write(tmp_path, cmap.replace('"M3"', '"M9"'))),
                 "--candidates", "cg_offset"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no column 'M9'" in err[0] and "motors.columns" in err[0]
    code = main(["diagnose", str(tmp_path / "f.mat"), "--candidates", "cg_offset"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--map MAP.toml" in err[0]


def test_multicopter_axes_and_a_rate_time_base(flight, tmp_path):
    """Body axes as PX4 logs a tail-sitter (x out of the belly, z down the thrust axis in hover; FRD,
    NED), a scalar-last quaternion, and a time base given as a rate: read back to the flight log."""
    t, cols = flight
    R = att.quat_to_dcm(np.column_stack([cols[c] for c in ("q_w", "q_x", "q_y", "q_z")]))
    # multicopter axes from their physical definition: x = the belly (pkg z), y = right wing, z = -thrust axis
    R_mc = np.stack([R[:, :, 2], R[:, :, 1], -R[:, :, 0]], axis=2)
    w = np.column_stack([cols[c] for c in ("omega_x", "omega_y", "omega_z")])
    w_mc = np.column_stack([w[:, 2], w[:, 1], -w[:, 0]])
    a = {"P": np.column_stack([cols[c] for c in ("p_n", "p_e", "p_d")]),
         "V": np.column_stack([cols[c] for c in ("v_n", "v_e", "v_d")]),
         "Q": Rotation.from_matrix(R_mc).as_quat(), "W": w_mc,
         "U": np.column_stack([cols[f"pwm_{i}"] for i in range(1, 5)])}
    savemat(tmp_path / "mc.mat", a)
    m = {"time": {"rate": 1 / float(np.median(np.diff(t)))}, "earth": {"frame": "NED"},
         "body": {"frame": "FRD", "axes": "multicopter"}, "position": {"columns": "P"}, "velocity": {"columns": "V"},
         "attitude": {"quaternion": "Q", "scalar": "last"}, "rates": {"columns": "W"},
         "motors": {"columns": "U", "unit": "normalised"}}
    log = read_mapped(tmp_path / "mc.mat", m)
    assert np.allclose(log.t, t - t[0], atol=1e-9)
    q = log.stack(["q_w", "q_x", "q_y", "q_z"])
    q0 = np.column_stack([cols[c] for c in ("q_w", "q_x", "q_y", "q_z")])
    assert np.allclose(np.abs(np.einsum("ij,ij->i", q, q0)), 1.0, atol=1e-12)
    for c in ("omega_x", "omega_y", "omega_z"):
        assert np.allclose(log[c], cols[c], atol=1e-12), c
    assert log.unavailable == [f"sigma_{i}" for i in range(1, 5)]
