"""Command-line safety: no input overwritten, sizes and addresses checked before the work, and
arguments that used to answer wrongly or silently refused (one line, exit 2).

Every case here is refused before any solver runs, so each takes well under a second once the
package is imported (the ULog cases write a two-second synthetic PX4 log first)."""
from __future__ import annotations

import hashlib
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tailsitter_opt._paths import data_dir
from tailsitter_opt.cli import build_parser, main
from tailsitter_opt.model.vehicle import default_vehicle_path, load_vehicle, vehicle_files

ROOT = Path(__file__).resolve().parents[1]


def run(argv, capsys):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def digest(p) -> str:
    return hashlib.sha256(Path(p).read_bytes()).hexdigest()


@pytest.fixture
def own_vehicle(tmp_path):
    """A vehicle file whose propeller and airframe tables are files beside it."""
    shutil.copy(data_dir() / "propellers" / "apc_9.5x4.5.csv", tmp_path / "prop.csv")
    shutil.copy(data_dir() / "aero" / "flying_wing_naca0015.csv", tmp_path / "aero.csv")
    text = default_vehicle_path().read_text(encoding="utf-8")
    text = text.replace('value = "apc_9.5x4.5"', 'value = "prop.csv"')
    text = text.replace('value = "flying_wing_naca0015"', 'value = "aero.csv"')
    v = tmp_path / "v.toml"
    v.write_text(text, encoding="utf-8")
    return v


# ---------------------------------------------------------------------------- inputs are never outputs
def test_vehicle_files_lists_the_file_and_its_tables(own_vehicle):
    files = vehicle_files(load_vehicle(own_vehicle))
    assert files["vehicle file"] == own_vehicle
    assert files["propeller.table"] == own_vehicle.parent / "prop.csv"
    assert files["airframe.aero_table"] == own_vehicle.parent / "aero.csv"
    builtin = vehicle_files(load_vehicle())
    assert builtin["propeller.table"] == data_dir() / "propellers" / "apc_9.5x4.5.csv"
    assert builtin["airframe.aero_table"] == data_dir() / "aero" / "flying_wing_naca0015.csv"


@pytest.mark.parametrize("command, table, what", [
    (["trim", "--pitch", "10"], "prop.csv", "propeller.table"),
    (["simulate", "--duration", "1"], "aero.csv", "airframe.aero_table"),
    (["transition"], "prop.csv", "propeller.table"),
    (["montecarlo", "--runs", "1"], "aero.csv", "airframe.aero_table"),
])
def test_a_table_the_vehicle_reads_is_refused_as_output_even_with_force(own_vehicle, capsys, command, table,
                                                                         what):
    target = own_vehicle.parent / table
    before = digest(target)
    flag = "--log" if command[0] == "transition" else "--out"
    code, _, err = run([*command, "--vehicle", own_vehicle, flag, target, "--force"], capsys)
    assert code == 2
    assert what in err and "reads" in err and str(target.name) in err and len(err.strip().splitlines()) == 1
    assert digest(target) == before


def test_the_vehicle_file_itself_is_refused(own_vehicle, capsys):
    before = digest(own_vehicle)
    code, _, err = run(["simulate", "--vehicle", own_vehicle, "--out", own_vehicle, "--force"], capsys)
    assert code == 2 and "--vehicle" in err and "reads" in err
    assert digest(own_vehicle) == before


def test_the_default_vehicle_is_an_input(tmp_path, capsys):
    """Without --vehicle the built-in file is read: it is an input, not merely an existing file."""
    code, _, err = run(["diagnose", tmp_path / "log.csv", "--write-fitted", default_vehicle_path()], capsys)
    assert code == 2 and "default vehicle file" in err and "pass --force" not in err
    table = data_dir() / "propellers" / "apc_9.5x4.5.csv"
    before = digest(table)
    code, _, err = run(["trim", "--pitch", "10", "--out", table, "--force"], capsys)
    assert code == 2 and "propeller.table of the default vehicle" in err
    assert digest(table) == before


def test_the_default_airfoil_polar_is_an_input(capsys):
    polar = data_dir() / "airfoils" / "clarky_tudelft_360.csv"
    before = digest(polar)
    code, _, err = run(["propeller", "build", data_dir() / "geometry" / "tudelft_8in_blade.csv", "--out", polar,
                        "--force"], capsys)
    assert code == 2 and "default --airfoil polar" in err
    assert digest(polar) == before


# ---------------------------------------------------------------------------- synthetic PX4 log
@pytest.fixture(scope="module")
def ulog(tmp_path_factory):
    """Two seconds of a hovering four-rotor vehicle as PX4 topics (no simulation: constant states)."""
    pytest.importorskip("pyulog")
    sys.path.insert(0, str(Path(__file__).parent))
    from ulog_writer import write_px4_flight

    from tailsitter_opt.model.layout import StateLayout
    veh = load_vehicle()
    lay = StateLayout.for_rotors(veh.n_rotors)
    t = np.arange(0.0, 2.0, 0.004)
    x = np.zeros((t.size, lay.nx))
    x[:, lay.quaternion] = [np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0]   # pitch 90 deg: hover
    x[:, lay.rotor_speed] = 600.0
    u = np.full((t.size, veh.n_rotors), 0.5)
    return write_px4_flight(tmp_path_factory.mktemp("ulog") / "hover.ulg", t, x, u, veh.battery_voltage, lay)


@pytest.mark.parametrize("motor_map, why", [("0,1", "names 2 rotor"), ("0,1,2,3,4", "names 5 rotor"),
                                            ("0,0,1,2", "named twice")])
def test_motor_map_must_name_each_rotor_once(ulog, tmp_path, capsys, motor_map, why):
    out = tmp_path / "log.csv"
    code, _, err = run(["import-ulog", ulog, "--motor-map", motor_map, "--out", out], capsys)
    assert code == 2 and "--motor-map" in err and why in err
    assert not out.exists()


def test_a_full_motor_map_imports_every_rotor(ulog, tmp_path, capsys):
    out = tmp_path / "log.csv"
    code, _, _ = run(["import-ulog", ulog, "--motor-map", "1,0,3,2", "--out", out], capsys)
    assert code == 0
    header = next(line for line in out.read_text().splitlines() if not line.startswith("#"))
    assert sum(c.startswith("pwm_") for c in header.split(",")) == 4


@pytest.mark.parametrize("flag, value", [("--t-end", "nan"), ("--t-start", "inf"), ("--t-end", "-inf")])
def test_non_finite_window_times_are_refused(ulog, capsys, flag, value):
    code, _, err = run(["import-ulog", ulog, f"{flag}={value}"], capsys)
    assert code == 2 and flag in err and "finite" in err


def test_non_finite_times_are_refused_by_the_api(ulog):
    from tailsitter_opt.io.ulog import import_ulog
    with pytest.raises(ValueError, match="t_end must be a finite time"):
        import_ulog(ulog, t_end=float("nan"))


def test_a_huge_row_rate_is_refused_before_the_grid(ulog, capsys):
    t0 = time.perf_counter()
    code, _, err = run(["import-ulog", ulog, "--rate", "1e9"], capsys)
    assert code == 2 and "--rate" in err and "10000" in err
    assert time.perf_counter() - t0 < 5
    from tailsitter_opt.io.ulog import MAX_ROWS, import_ulog
    with pytest.raises(ValueError, match="more than the limit of"):
        import_ulog(ulog, rate=2.0 * MAX_ROWS)      # 2 s of log at this rate: 4 MAX_ROWS rows


# ---------------------------------------------------------------------------- arguments answered silently
def test_a_parameter_given_twice_is_refused(capsys):
    code, _, err = run(["sweep", "--param", "body.mass=1.4", "--param", "body.mass=1.6"], capsys)
    assert code == 2 and "body.mass" in err and "twice" in err


@pytest.mark.parametrize("command", ["trim", "linearize"])
def test_an_empty_pitch_is_refused(capsys, command):
    code, _, err = run([command, "--pitch", ""], capsys)
    assert code == 2 and "--pitch" in err


@pytest.mark.parametrize("text", [",,,", "", " , "])
def test_an_empty_candidate_list_is_refused(tmp_path, capsys, text):
    code, _, err = run(["diagnose", tmp_path / "log.csv", "--candidates", text], capsys)
    assert code == 2 and "--candidates" in err and "no effect named" in err


def test_a_closed_stdout_is_one_line_and_nonzero():
    r = subprocess.run(["sh", "-c", f'"{sys.executable}" -m tailsitter_opt info --json >&-'], capture_output=True,
                       text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "standard output is closed" in r.stderr
    assert "Traceback" not in r.stderr and "AttributeError" not in r.stderr


def test_air_data_has_the_api_spelling():
    ap = build_parser()
    args = ap.parse_args(["montecarlo", "--air-data", "noisy probe"])
    assert args.air_data == "noisy probe"
    assert ap.parse_args(["montecarlo", "--air-data", "noisy-probe"]).air_data == "noisy probe"
    assert ap.parse_args(["montecarlo", "--air-data", "mean wind"]).air_data == "mean wind"
    from tailsitter_opt.sim.robust import parse_air_data
    parse_air_data(args.air_data)            # the API takes the stored spelling as it is
    with pytest.raises(SystemExit):
        ap.parse_args(["montecarlo", "--air-data", "probes"])


# ---------------------------------------------------------------------------- bounds before the work
def test_a_too_short_campaign_flight_is_refused(capsys):
    code, _, err = run(["montecarlo", "--runs", "2", "--duration", "0.001"], capsys)
    assert code == 2 and "--duration" in err and "0.1" in err
    from tailsitter_opt.campaign.montecarlo import CampaignSpec
    with pytest.raises(ValueError, match="duration must be a finite number of seconds >= 0.1"):
        CampaignSpec(vehicle=load_vehicle(), scenario="hover", duration=0.001)


def test_too_many_runs_are_refused(capsys):
    code, _, err = run(["montecarlo", "--runs", "10000000", "--duration", "0.001"], capsys)
    assert code == 2 and "--runs" in err and "100000" in err


def test_more_workers_than_cpus_are_refused(capsys):
    from tailsitter_opt.campaign.engine import cpu_count
    n = cpu_count() + 1
    code, _, err = run(["montecarlo", "--runs", "2", "--workers", n], capsys)
    assert code == 2 and f"--workers {n}" in err and "CPU" in err
    code, _, err = run(["sweep", "--param", "body.mass=1.4", "--workers", n], capsys)
    assert code == 2 and "--workers" in err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_closed_scheduler_port_is_answered_at_once(capsys):
    t0 = time.perf_counter()
    code, _, err = run(["montecarlo", "--runs", "2", "--scheduler", f"tcp://127.0.0.1:{_free_port()}"], capsys)
    assert code == 2 and "--scheduler" in err and "cannot connect" in err
    assert time.perf_counter() - t0 < 5


@pytest.mark.parametrize("address", ["notanaddress", "tcp://", "tcp://host", "http://127.0.0.1:8786",
                                     "tcp://127.0.0.1:99999"])
def test_a_malformed_scheduler_address_is_refused(capsys, address):
    code, _, err = run(["sweep", "--param", "body.mass=1.4", "--scheduler", address], capsys)
    assert code == 2 and "--scheduler" in err and "expected an address" in err


def test_a_server_that_is_not_dask_is_refused():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def answer():
        with srv:
            for _ in range(2):
                c, _ = srv.accept()
                with c:
                    c.sendall(b"HTTP/1.0 200 OK\r\n\r\nhello")
    threading.Thread(target=answer, daemon=True).start()
    from tailsitter_opt.campaign.engine import check_scheduler
    with pytest.raises(ValueError, match="not a Dask scheduler"):
        check_scheduler(f"tcp://127.0.0.1:{srv.getsockname()[1]}", timeout=2.0)


def test_a_dask_scheduler_passes_the_probe():
    pytest.importorskip("distributed")
    import asyncio

    from distributed import Scheduler

    from tailsitter_opt.campaign.engine import check_scheduler

    async def probe():
        async with Scheduler(port=0, dashboard_address=None) as s:
            await asyncio.get_running_loop().run_in_executor(None, check_scheduler, s.address)
    asyncio.run(probe())
