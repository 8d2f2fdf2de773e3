"""Reliability across the command line: the disk cache, output files, one-line errors, bounded work.

Each test reproduces one finding of the reliability review (a crash, a lost file, a traceback, an
unbounded run) and asserts the fixed behaviour.
"""
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tailsitter_opt import _cache
from tailsitter_opt.cli import UsageError
from tailsitter_opt.cli._common import OutputPlan, check_work

ROOT = Path(__file__).resolve().parents[1]
HAVE_CC = shutil.which("gcc") or shutil.which("cc")


def cli(*args, env=None, stdout=subprocess.PIPE, timeout=180):
    e = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **(env or {}))
    code = "import sys; from tailsitter_opt.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], stdout=stdout, stderr=subprocess.PIPE,
                          text=True, cwd=ROOT, env=e, timeout=timeout)


def one_line_error(r, code=2):
    return r.returncode == code and r.stderr.strip().count("\n") == 0 and "error" in r.stderr \
        and "Traceback" not in r.stderr


# ------------------------------------------------------------------ the disk cache

JIT_SCRIPT = textwrap.dedent("""
    import casadi as ca, sys
    from tailsitter_opt._jit import compile_function
    x = ca.SX.sym("x", 3)
    f = ca.Function("rel_test_f", [x], [ca.sin(x) * ca.sumsqr(x)])
    g = compile_function(f)
    print(float(ca.norm_2(g([0.1, 0.2, 0.3]) - f([0.1, 0.2, 0.3]))))
""")


def _jit_runs(cache, n):
    env = dict(os.environ, TAILSITTER_OPT_CACHE=str(cache),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs = [subprocess.Popen([sys.executable, "-c", JIT_SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True, env=env) for _ in range(n)]
    return [(p.wait(timeout=180), *p.communicate()) for p in procs]


def _sos(cache):
    return sorted((cache / "jit").glob("rel_test_f_*.so"))


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_concurrent_jit_on_empty_cache_builds_one_verified_library(tmp_path):
    cache = tmp_path / "cache"
    for code, out, err in _jit_runs(cache, 3):
        assert code == 0, err
        assert float(out) < 1e-12
    sos = _sos(cache)
    assert len(sos) == 1
    meta = json.loads(sos[0].with_name(sos[0].name + ".meta.json").read_text())
    assert meta["size"] == sos[0].stat().st_size and len(meta["sha256"]) == 64
    assert not [q for q in (cache / "jit").iterdir() if ".part" in q.name]  # no temporaries left


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_truncated_library_is_rebuilt_not_loaded_even_by_concurrent_runs(tmp_path):
    # before: a truncated .so reached casadi.external -> SIGBUS (exit 135) on every later run
    cache = tmp_path / "cache"
    assert _jit_runs(cache, 1)[0][0] == 0
    so = _sos(cache)[0]
    good = so.read_bytes()
    so.write_bytes(good[: len(good) // 3])
    for code, out, err in _jit_runs(cache, 3):
        assert code == 0, err
        assert float(out) < 1e-12
    assert so.read_bytes() == good  # rebuilt (gcc is deterministic for the same source and flags)


def test_damaged_record_or_file_is_not_verified(tmp_path):
    built = []

    def build(tmp):
        built.append(1)
        tmp.write_bytes(b"artefact-bytes" * 100)

    p = _cache.get_or_build(tmp_path, "a.bin", build)
    assert _cache.get_or_build(tmp_path, "a.bin", build) == p and len(built) == 1
    p.write_bytes(b"artefact-bytes" * 99 + b"artefact-byteX")  # same size, other content
    _cache.get_or_build(tmp_path, "a.bin", build)
    assert len(built) == 2 and p.read_bytes() == b"artefact-bytes" * 100
    (tmp_path / "a.bin.meta.json").write_text("{not json")
    _cache.get_or_build(tmp_path, "a.bin", build)
    assert len(built) == 3


def test_prune_skips_a_file_another_process_removed_meanwhile(tmp_path, monkeypatch):
    # CI (pytest -n auto): two workers pruned one folder; a file listed by one was gone before its
    # stat, and the model build failed with FileNotFoundError
    for i in range(5):
        f = tmp_path / f"m_{i}.casadi.json"
        f.write_text(str(i))
        os.utime(f, (1000 + i, 1000 + i))
    listed = Path.glob

    def glob_with_a_vanished_file(self, pattern):
        return iter([*listed(self, pattern), self / "m_gone.casadi.json"])
    monkeypatch.setattr(Path, "glob", glob_with_a_vanished_file)
    _cache.prune(tmp_path, "m_*.casadi.json", keep=2)
    monkeypatch.undo()
    assert sorted(q.name for q in tmp_path.glob("m_*.casadi.json")) == ["m_3.casadi.json", "m_4.casadi.json"]


def test_code_generation_from_two_threads_at_once_keeps_the_working_directory():
    """A campaign compiles from two threads in one process; the C source is generated into its own
    folder without changing the process's working directory (the two threads used to race on
    ``os.chdir``: one read its source from the other's folder, FileNotFoundError)."""
    import os
    import threading

    import casadi as ca

    from tailsitter_opt._jit import _generate_c
    x = ca.SX.sym("x", 3)
    funs = [ca.Function(f"race_{i}", [x], [ca.sin(x) * (i + 1)]) for i in range(6)]
    cwd, out, errors = os.getcwd(), {}, []

    def work(i):
        try:
            for _ in range(15):
                out[i] = _generate_c(funs[i])
        except Exception as e:      # noqa: BLE001 - collected and asserted below
            errors.append(repr(e))
    threads = [threading.Thread(target=work, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and os.getcwd() == cwd
    assert all(f"race_{i}" in out[i].decode() for i in range(6))


def test_failed_build_leaves_nothing(tmp_path):
    def build(tmp):
        tmp.write_bytes(b"half")
        raise RuntimeError("compiler died")

    with pytest.raises(RuntimeError):
        _cache.get_or_build(tmp_path, "b.bin", build)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["b.bin.lock"]


def test_cache_path_that_is_a_file_names_the_variable(tmp_path, monkeypatch):
    f = tmp_path / "cachefile"
    f.write_text("x")
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(f))
    with pytest.raises(ValueError, match="TAILSITTER_OPT_CACHE"):
        _cache.cache_root("jit")
    from tailsitter_opt._jit import cache_dir
    with pytest.raises(ValueError, match="TAILSITTER_OPT_CACHE"):
        cache_dir()


def test_atomic_path_keeps_the_old_file_when_interrupted(tmp_path):
    target = tmp_path / "a.csv"
    target.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with _cache.atomic_path(target) as tmp:
            tmp.write_text("half of the new")
            raise KeyboardInterrupt
    assert target.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["a.csv"]


# ------------------------------------------------------------------ output plans

def _plan(force=False, **outs):
    plan = OutputPlan(force=force)
    for flag, (path, kw) in outs.items():
        plan.file(f"--{flag}", path, **kw)
    return plan


def test_log_whose_sidecar_is_itself_is_refused(tmp_path):
    # before: simulate --out run.json wrote the CSV, then its sidecar over it (log lost, exit 0)
    plan = _plan(out=(tmp_path / "run.json", {"sidecars": (".json",)}))
    with pytest.raises(UsageError, match="own sidecar"):
        plan.check()


def test_out_and_plot_on_one_path_refused(tmp_path):
    plan = _plan(out=(tmp_path / "x.png", {"sidecars": (".json",)}), plot=(tmp_path / "x.png", {}))
    with pytest.raises(UsageError, match="--plot and --out|--out and --plot"):
        plan.check()
    plan = _plan(out=(tmp_path / "x.csv", {"sidecars": (".json",)}), log=(tmp_path / "x.json", {}))
    with pytest.raises(UsageError, match="sidecar"):
        plan.check()


def test_output_equal_to_input_refused_even_with_force(tmp_path):
    src = tmp_path / "cmd.csv"
    src.write_text("t\n0\n")
    plan = _plan(force=True, out=(src, {"sidecars": (".json",)}))
    plan.input("--commands", src)
    with pytest.raises(UsageError, match="input"):
        plan.check()


def test_folder_where_a_file_is_expected_refused_even_with_force(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    for force in (False, True):
        with pytest.raises(UsageError, match="is a folder"):
            _plan(force=force, out=(d, {})).check()
    f = tmp_path / "f.txt"
    f.write_text("keep")
    plan = OutputPlan(force=True)
    plan.folder("--report", f)
    with pytest.raises(UsageError, match="is a file"):
        plan.check()
    assert f.read_text() == "keep"


def test_existing_file_needs_force_and_missing_parents_are_created(tmp_path):
    f = tmp_path / "a.csv"
    f.write_text("old")
    with pytest.raises(UsageError, match="--force"):
        _plan(out=(f, {})).check()
    new = tmp_path / "x" / "y" / "b.csv"
    plan = _plan(out=(new, {"sidecars": (".json",)}))
    with plan:
        plan.tmp("--out").write_text("log")
        plan.tmp("--out").with_suffix(".json").write_text("{}")
    assert new.read_text() == "log" and new.with_suffix(".json").read_text() == "{}"
    # a failed run removes its temporaries and the folders it created
    new2 = tmp_path / "p" / "q" / "c.csv"
    plan = _plan(out=(new2, {"sidecars": (".json",)}))
    with pytest.raises(RuntimeError):
        with plan:
            plan.tmp("--out").write_text("half")
            raise RuntimeError("solver failed")
    assert not (tmp_path / "p").exists()


def test_parent_that_is_a_file_refused(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(UsageError, match="is a file"):
        _plan(out=(f / "a.csv", {})).check()


def test_plot_suffix_checked_up_front(tmp_path):
    from tailsitter_opt.cli._common import IMAGE_SUFFIXES
    with pytest.raises(UsageError, match=r"\.png"):
        _plan(plot=(tmp_path / "a.csv", {"suffixes": IMAGE_SUFFIXES})).check()


def test_work_bounds():
    check_work("--N", 100, "transition_N")
    with pytest.raises(UsageError, match="--allow-large"):
        check_work("--N", 100000, "transition_N")
    check_work("--N", 100000, "transition_N", allow_large=True)
    with pytest.raises(UsageError, match="not finite"):
        check_work("--duration", float("inf"), "sim_steps", allow_large=True)


# ------------------------------------------------------------------ one-line errors

def test_argparse_errors_are_one_line():
    for args in (["nosuchcommand"], ["trim", "--climb", "abc"], ["transition", "--N", "x"], ["trim", "--bogus"]):
        r = cli(*args)
        assert one_line_error(r), (args, r.stderr)


def test_info_json_into_a_full_disk_is_one_line(tmp_path):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    with open("/dev/full", "w") as full:
        r = cli("info", "--json", stdout=full)
    assert r.returncode != 0 and r.stderr.strip().count("\n") == 0, r.stderr
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr
    assert "No space left" in r.stderr


def test_cli_environment_keeps_pygame_quiet(monkeypatch):
    from tailsitter_opt.cli import _quiet_environment
    monkeypatch.delenv("PYGAME_HIDE_SUPPORT_PROMPT", raising=False)
    monkeypatch.delenv("SDL_AUDIODRIVER", raising=False)
    _quiet_environment()
    assert os.environ["PYGAME_HIDE_SUPPORT_PROMPT"] == "1" and os.environ["SDL_AUDIODRIVER"] == "dummy"


def test_cache_file_instead_of_folder_is_a_one_line_cli_error(tmp_path):
    f = tmp_path / "cachefile"
    f.write_text("x")
    r = cli("simulate", "--duration", "0.1", "--jit", "yes", "--json", env={"TAILSITTER_OPT_CACHE": str(f)})
    assert one_line_error(r), r.stderr
    assert "TAILSITTER_OPT_CACHE" in r.stderr


# ------------------------------------------------------------------ vehicle files

VEHICLE = ROOT / "data" / "vehicles" / "zhang2017.toml"


def _vehicle_text(**subs):
    text = VEHICLE.read_text()
    for old, new in subs.values():
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def _load(tmp_path, text, name="v.toml"):
    from tailsitter_opt.model.vehicle import load_vehicle
    p = tmp_path / name
    p.write_text(text)
    return load_vehicle(p)


def test_misspelt_meta_key_is_flagged(tmp_path):
    with pytest.raises(ValueError, match=r"meta\.nmae"):
        _load(tmp_path, _vehicle_text(a=('name = "zhang2017"', 'nmae = "zhang2017"')))


def test_rotors_at_the_same_point_rejected(tmp_path):
    import tomllib

    from tailsitter_opt.model.vehicle import vehicle_from_dict
    doc = tomllib.loads(VEHICLE.read_text())
    doc["rotor"][1]["position"] = dict(doc["rotor"][0]["position"])
    with pytest.raises(ValueError, match=r"rotor\[1\]\.position.*same point"):
        vehicle_from_dict(doc)


def test_bad_propeller_table_names_its_field_and_never_echoes_the_file(tmp_path):
    secret = tmp_path / "notes.csv"
    secret.write_text("PRIVATE-HEADER-TEXT,other\n1,2\n")
    bad = _vehicle_text(a=('value = "apc_9.5x4.5"', f'value = "{secret}"'))
    from tailsitter_opt.model.dynamics import Model
    with pytest.raises(ValueError) as ei:
        Model(_load(tmp_path, bad))
    assert "propeller.table" in str(ei.value) and "PRIVATE" not in str(ei.value)
    missing = _vehicle_text(a=('value = "apc_9.5x4.5"', 'value = "no_such_prop"'))
    with pytest.raises(ValueError, match=r"propeller\.table"):
        _load(tmp_path, missing)
    r = cli("info", "--vehicle", str(tmp_path / "v.toml"))
    assert one_line_error(r) and "propeller.table" in r.stderr


def test_relative_table_path_is_resolved_against_the_vehicle_file(tmp_path):
    (tmp_path / "tables").mkdir()
    shutil.copy(ROOT / "data" / "propellers" / "apc_9.5x4.5.csv", tmp_path / "tables" / "mine.csv")
    veh = _load(tmp_path, _vehicle_text(a=('value = "apc_9.5x4.5"', 'value = "tables/mine.csv"')))
    assert Path(veh.propeller_table) == (tmp_path / "tables" / "mine.csv").resolve()
    from tailsitter_opt.model.dynamics import Model
    assert Model(veh).propeller.diameter_m == pytest.approx(veh.prop_diameter, abs=1e-3)
    # the same file from another working folder
    r = cli("info", "--vehicle", str(tmp_path / "v.toml"), "--json")
    assert r.returncode == 0, r.stderr


def test_binary_vehicle_file_is_a_clean_error(tmp_path):
    p = tmp_path / "v.toml"
    p.write_bytes(bytes(range(256)))
    from tailsitter_opt.model.vehicle import load_vehicle
    with pytest.raises(ValueError, match="not a text"):
        load_vehicle(p)


# ------------------------------------------------------------------ API parameter checks

def test_model_check_params_names_the_parameter():
    from tailsitter_opt.model.dynamics import Model
    from tailsitter_opt.model.effects_library import library
    from tailsitter_opt.model.vehicle import load_vehicle
    m = Model(load_vehicle(), library(["cg_offset"]))
    assert np.array_equal(m.check_params(None), m.p0)
    name = m.param_names[0]
    for bad, what in ((np.nan, "finite"), (m.p_upper[0] + 1.0, "bounds")):
        p = m.p0.copy()
        p[0] = bad
        with pytest.raises(ValueError, match=rf"{name}.*{what}"):
            m.check_params(p)
    with pytest.raises(ValueError, match="entries"):
        m.check_params(np.zeros(m.np + 1))


def test_api_refuses_parameters_outside_bounds_naming_them():
    # before: tso.simulate(p=...) accepted any value, and a NaN was blamed on the state p_n
    import tailsitter_opt as tso
    from tailsitter_opt.model.effects_library import library
    eff = library(["cg_offset"])
    m = tso.Model(tso.load_vehicle(), eff)
    bad = m.p0.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match=m.param_names[0]):
        tso.simulate(None, "fig11", effects=eff, p=bad, duration=0.1, jit=False, progress=False)
    bad[0] = m.p_upper[0] * 10 + 1
    with pytest.raises(ValueError, match=rf"{m.param_names[0]}.*bounds"):
        tso.trim(m, 12.0, p=bad)  # a model with effects is accepted in place of a vehicle


# ------------------------------------------------------------------ every command's outputs

def _files(d):
    return sorted(q.name for q in Path(d).iterdir())


def test_simulate_out_json_refused_before_work(tmp_path):
    r = cli("simulate", "--out", str(tmp_path / "run.json"))
    assert one_line_error(r) and "sidecar" in r.stderr
    assert _files(tmp_path) == []


def test_transition_log_json_refused_before_work(tmp_path):
    r = cli("transition", "--log", str(tmp_path / "t.json"))
    assert one_line_error(r) and "sidecar" in r.stderr
    assert _files(tmp_path) == []


def test_out_and_plot_on_the_same_path_refused_in_every_command(tmp_path):
    x = str(tmp_path / "x.png")
    for args in (["simulate", "--out", x, "--plot", x], ["trim", "--pitch", "12", "--out", x, "--plot", x],
                 ["transition", "--log", x, "--plot", x]):
        r = cli(*args)
        assert one_line_error(r) and "same file" in r.stderr, (args, r.stderr)
    assert _files(tmp_path) == []


def test_diagnose_report_given_a_file_refused_also_with_bench(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("t\n0\n")
    f = tmp_path / "report.txt"
    f.write_text("keep me")
    for extra in ([], ["--bench"], ["--force"]):
        r = cli("diagnose", str(log), "--report", str(f), *extra)
        assert one_line_error(r) and "is a file" in r.stderr, (extra, r.stderr)
    r = cli("diagnose", str(log), "--report", str(log), "--force")
    assert one_line_error(r)
    assert f.read_text() == "keep me" and log.read_text() == "t\n0\n"


def test_force_on_a_folder_refused(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "inside").write_text("keep")
    for args in (["simulate", "--out", str(d), "--force"], ["trim", "--pitch", "12", "--out", str(d), "--force"],
                 ["transition", "--plot", str(d) + ".png", "--log", str(d), "--force"]):
        r = cli(*args)
        assert one_line_error(r) and "folder" in r.stderr, (args, r.stderr)
    assert (d / "inside").read_text() == "keep"


def test_unbounded_work_refused_quickly():
    for args in (["simulate", "--duration", "1e7"], ["simulate", "--physics-rate", "1e9"],
                 ["transition", "--N", "100000"], ["trim", "--pitch", "0:90:1e-6"],
                 ["linearize", "--pitch", "0:90:1e-6"]):
        r = cli(*args, timeout=60)
        assert one_line_error(r) and "--allow-large" in r.stderr, (args, r.stderr)


def test_transition_infinite_duration_is_a_usage_error():
    r = cli("transition", "--duration", "inf", timeout=60)
    assert one_line_error(r) and "--duration" in r.stderr


def test_missing_parent_folders_are_created_by_every_command(tmp_path):
    # before: trim --out refused a missing folder while simulate created one
    out = tmp_path / "a" / "b" / "trim.csv"
    r = cli("trim", "--pitch", "12", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert out.is_file() and _files(out.parent) == ["trim.csv"]
    log = tmp_path / "c" / "run.csv"
    r = cli("simulate", "--duration", "0.2", "--jit", "no", "--out", str(log), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["log"] == str(log)
    assert _files(log.parent) == ["run.csv", "run.json"]  # no temporaries left


def test_existing_outputs_kept_without_force(tmp_path):
    log = tmp_path / "run.csv"
    log.write_text("precious")
    r = cli("simulate", "--duration", "0.2", "--out", str(log))
    assert one_line_error(r) and "--force" in r.stderr
    side = tmp_path / "t.json"
    side.write_text("precious")
    r = cli("transition", "--log", str(tmp_path / "t.csv"))
    assert one_line_error(r) and "t.json" in r.stderr
    assert log.read_text() == "precious" and side.read_text() == "precious"


def test_low_simulation_rates_warn():
    # before: --physics-rate 10 --control-rate 10 exited 0 with a 19 m altitude error and no word
    r = cli("simulate", "--physics-rate", "10", "--control-rate", "10", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["altitude_error_max_m"] > 1.0  # the flight really is bad
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert any("--control-rate 10 Hz is too low" in ln for ln in warn)
    assert any("--physics-rate 10 Hz is too low" in ln for ln in warn)
    r = cli("simulate", "--physics-rate", "500", "--control-rate", "100", "--json")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


# ------------------------------------------------------------------ property-based bad-input suite

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30), st.lists(st.floats(-10, 10), max_size=4),
    st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3), min_size=3, max_size=3),
    st.dictionaries(st.text(max_size=8), st.integers(), max_size=3))


def _mutations():
    import tomllib
    doc = tomllib.loads(VEHICLE.read_text())
    paths = []
    for sec, body in doc.items():
        if isinstance(body, dict):
            paths.append((sec,))
            for k, v in body.items():
                paths.append((sec, k))
                if isinstance(v, dict):
                    paths += [(sec, k, kk) for kk in v]
        else:
            for i, r in enumerate(body):
                paths += [(sec, i, k) for k in r] + [(sec, i, k, "value") for k in r]
    return doc, paths


_DOC, _PATHS = _mutations()


def _apply(doc, path, op, value, new_key):
    import copy
    d = copy.deepcopy(doc)
    node = d
    for k in path[:-1]:
        node = node[k]
    last = path[-1]
    if op == "delete":
        del node[last]
    elif op == "rename" and isinstance(last, str):
        node[new_key or "x"] = node.pop(last)
    else:
        node[last] = value
    return d


@settings(max_examples=200, deadline=None)
@given(path=st.sampled_from(_PATHS), op=st.sampled_from(["delete", "rename", "set"]), value=_VALUES,
       new_key=st.text(min_size=1, max_size=10))
def test_vehicle_loader_property_clean_error_or_valid_vehicle(path, op, value, new_key):
    from tailsitter_opt.model.vehicle import Vehicle, vehicle_from_dict
    doc = _apply(_DOC, path, op, value, new_key)
    try:
        v = vehicle_from_dict(doc, path=str(VEHICLE))
    except ValueError as e:
        msg = str(e)
        assert msg.startswith("vehicle field") and "\n" not in msg and len(msg) < 600, msg
        return
    assert isinstance(v, Vehicle)
    assert v.mass > 0 and np.all(np.linalg.eigvalsh(v.inertia) > 0) and v.n_rotors >= 1


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(st.text(max_size=200).map(str.encode), st.binary(max_size=200)))
def test_vehicle_file_property_garbage_is_a_clean_error(tmp_path, data):
    from tailsitter_opt.model.vehicle import load_vehicle
    p = tmp_path / "v.toml"
    p.write_bytes(data)
    with pytest.raises(ValueError) as ei:
        load_vehicle(p)
    assert "\n" not in str(ei.value)


class _Reached(BaseException):
    """Raised by the stand-ins of the capabilities: the arguments were accepted."""


def _reached(*a, **k):
    raise _Reached


_FLAG_VALUES = st.one_of(st.sampled_from(["0", "12", "-1", "1e9", "nan", "inf", "-inf", "0:90:1", "0:90:0",
                                          "90:0:-1", "0:90:1e-9", "1,2,3", "a:b", "", " ", "1,2", "1,2,x",
                                          "--json", "1e308", "light", "fig11", "nosuch"]),
                         st.text(max_size=12))
_COMMAND_FLAGS = {
    "trim": ["--pitch", "--climb", "--turn-rate", "--sideslip", "--wind", "--out", "--plot", "--vehicle"],
    "linearize": ["--pitch", "--climb", "--subset", "--vehicle"],
    "simulate": ["--scenario", "--duration", "--wind", "--turbulence", "--seed", "--effect", "--physics-rate",
                 "--control-rate", "--log-rate", "--out", "--plot", "--jit", "--vehicle"],
    "transition": ["--to-pitch", "--objective", "--N", "--method", "--duration", "--altitude-band",
                   "--pitch-rate-max", "--plot", "--log", "--track", "--vehicle"],
    "diagnose": ["--report", "--candidates", "--vehicle"],
    "info": ["--vehicle"],
}
_SWITCHES = ["--json", "--force", "--allow-large", "--back", "--no-closed-loop", "--bench", "--no-rollouts"]


@st.composite
def _argv(draw, paths):
    cmd = draw(st.sampled_from(sorted(_COMMAND_FLAGS)))
    argv = [cmd]
    if cmd == "diagnose":
        argv.append(draw(st.sampled_from(paths)))
    for flag in draw(st.lists(st.sampled_from(_COMMAND_FLAGS[cmd] + _SWITCHES), max_size=4)):
        argv.append(flag)
        if flag not in _SWITCHES:
            path_flag = flag in ("--out", "--plot", "--log", "--report", "--vehicle")
            argv.append(draw(st.sampled_from(paths)) if path_flag and draw(st.booleans())
                        else draw(_FLAG_VALUES))
    return argv


def test_cli_argument_property_clean_error_or_accepted(tmp_path, monkeypatch, capsys):
    """Every generated command line ends in exit 2 with one line on stderr, or reaches the work
    (the capabilities are replaced by stand-ins); no file the user has is changed."""
    import tailsitter_opt.analysis.trim as trim_mod
    import tailsitter_opt.diagnosis.pipeline as pipe
    import tailsitter_opt.model.dynamics as dyn
    import tailsitter_opt.sim.simulator as simmod
    import tailsitter_opt.transition as tmod
    from tailsitter_opt.cli import main
    for mod, name in ((trim_mod, "trim_curve"), (simmod, "simulate"), (tmod, "optimize_transition"),
                      (pipe, "diagnose"), (dyn, "Model")):
        monkeypatch.setattr(mod, name, _reached)
    import tailsitter_opt.diagnosis.bench as bench
    monkeypatch.setattr(bench, "diagnose_bench", _reached)
    keep = {tmp_path / "keep.csv": "precious csv", tmp_path / "keep.json": "{\"precious\": 1}",
            tmp_path / "keep.png": "precious png"}
    for p, text in keep.items():
        p.write_text(text)
    (tmp_path / "dir").mkdir()
    paths = [str(p) for p in keep] + [str(tmp_path / "dir"), str(tmp_path / "new" / "out.csv"),
                                      str(tmp_path / "new.png"), str(VEHICLE), str(tmp_path / "missing.toml")]

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
    @given(argv=_argv(paths))
    def run(argv):
        capsys.readouterr()
        try:
            code = main(argv)
        except _Reached:
            code = None
        except SystemExit as e:  # argparse
            code = e.code
        seen.add("reached" if code is None else code)
        err = capsys.readouterr().err
        if code is not None:
            assert code in (0, 2), (argv, code, err)
            if code == 2:
                assert err.strip().count("\n") == 0 and "error" in err, (argv, err)
            assert "Traceback" not in err
        for p, text in keep.items():
            assert p.read_text() == text, (argv, p)
        assert not [q for q in tmp_path.rglob("*.part*")], argv

    seen = set()
    run()
    assert {"reached", 2} <= seen  # both kinds of outcome were generated


# ------------------------------------------------------------------ serialized model Functions (issue 13)

MODEL_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    import tailsitter_opt as tso
    if len(sys.argv) > 2:
        tso.__version__ = sys.argv[2]
    veh = tso.load_vehicle(sys.argv[1] if sys.argv[1] != "-" else None)
    m = tso.Model(veh)
    rng = np.random.default_rng(3)
    out = []
    for _ in range(3):
        x = m.make_state(velocity=rng.normal(0, 5, 3), omega=rng.normal(0, 1, 3), rotor_speed=600 + 50 * rng.random())
        u, w = rng.random(m.nu), rng.normal(0, 2, 3)
        vals = [m.xdot(x, u, w)] + list(m.eval_breakdown(x, u, w).values()) + \\
               [np.atleast_1d(v) for v in m.eval_outputs(x, u, w).values()]
        out.append(np.concatenate([np.ravel(v) for v in vals]).tolist())
    import casadi as ca
    e = ca.Function("e", [m.sym.x, m.sym.u, m.sym.w, m.sym.p], [m.expr("m_aero"), m.expr("R")])
    out.append(np.concatenate([np.ravel(np.asarray(v)) for v in e(x, u, w, m.p0)]).tolist())
    print(json.dumps({"from_cache": m.from_cache, "values": out}))
""")


def _model_run(cache, vehicle="-", version=None):
    env = dict(os.environ, TAILSITTER_OPT_CACHE=str(cache), OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    args = [sys.executable, "-c", MODEL_SCRIPT, str(vehicle)] + ([version] if version else [])
    r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _model_files(cache):
    return sorted((cache / "functions").glob("model_*.casadi.json"))


def test_cached_model_functions_in_a_new_process_equal_a_fresh_build(tmp_path):
    cache = tmp_path / "cache"
    fresh = _model_run(cache)
    assert fresh["from_cache"] is False and len(_model_files(cache)) == 1
    loaded = _model_run(cache)
    assert loaded["from_cache"] is True
    assert loaded["values"] == fresh["values"]  # bit for bit: the same instructions
    # a damaged file is rebuilt, never used
    f = _model_files(cache)[0]
    f.write_bytes(f.read_bytes()[:1000])
    again = _model_run(cache)
    assert again["from_cache"] is False and again["values"] == fresh["values"]
    assert _model_run(cache)["from_cache"] is True


def test_model_cache_of_another_vehicle_table_or_version_is_not_used(tmp_path):
    cache = tmp_path / "cache"
    base = _model_run(cache)
    heavier = tmp_path / "heavier.toml"
    heavier.write_text(VEHICLE.read_text().replace("value = 1.50, unit = \"kg\"", "value = 1.60, unit = \"kg\""))
    other = _model_run(cache, heavier)
    assert other["from_cache"] is False and other["values"] != base["values"]
    # same numbers, another propeller table file with one coefficient changed
    table = (ROOT / "data" / "propellers" / "apc_9.5x4.5.csv").read_text().splitlines()
    i = next(k for k, ln in enumerate(table) if ln and ln[0].isdigit())
    cells = table[i].split(",")
    cells[-1] = repr(float(cells[-1]) * 1.01)
    table[i] = ",".join(cells)
    (tmp_path / "prop.csv").write_text("\n".join(table) + "\n")
    tabled = tmp_path / "tabled.toml"
    tabled.write_text(VEHICLE.read_text().replace('value = "apc_9.5x4.5"', 'value = "prop.csv"'))
    assert _model_run(cache, tabled)["from_cache"] is False
    assert _model_run(cache, version="99.0")["from_cache"] is False
    assert len(_model_files(cache)) == 4
    assert _model_run(cache)["from_cache"] is True


def test_function_cache_keeps_a_bounded_number_of_entries(tmp_path, monkeypatch):
    import casadi as ca
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(tmp_path))
    monkeypatch.setattr(_cache, "MAX_ENTRIES", 3)
    x = ca.SX.sym("x")
    for k in range(5):
        f = _cache.cached_function("demo", f"key{k}", lambda k=k: ca.Function("f", [x], [x + k]))
        assert float(f(1.0)) == 1.0 + k
    assert len(list((tmp_path / "functions").glob("demo_*.casadi.json"))) == 3
    assert float(_cache.cached_function("demo", "key4", lambda: None)(1.0)) == 5.0  # loaded, not rebuilt


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_compiled_rollout_is_found_by_content_and_used_by_default(tmp_path, monkeypatch):
    import tailsitter_opt as tso
    import tailsitter_opt.sim.engine as eng_mod
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(tmp_path))
    kw = dict(duration=0.4, progress=False)
    ref = tso.simulate(None, "fig11", jit=False, **kw)
    assert ref.settings["jit"] is False  # auto with an empty cache: interpreted for a short flight
    hit = tso.simulate(None, "fig11", jit=True, **kw)  # compiles once
    assert np.allclose(hit.x, ref.x, rtol=0, atol=1e-9)
    eng_mod._ENGINES.clear()
    eng_mod._MODELS.clear()
    auto = tso.simulate(None, "fig11", **kw)  # a new engine finds the library by its content key
    assert auto.settings["jit"] is True and np.allclose(auto.x, ref.x, rtol=0, atol=1e-9)
