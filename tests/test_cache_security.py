"""What the disk cache trusts, and how it waits.

The cache loads compiled libraries and serialized CasADi Functions, which run code; its size and
SHA-256 records only catch damage (whoever can write a file can write its record).  So it trusts
only the user's own private folder, never unpickles anything, checks its environment before any
work, and never waits for a lock without saying who holds it or without a bound.
"""
import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from tailsitter_opt import _cache

ROOT = Path(__file__).resolve().parents[1]
HAVE_CC = shutil.which("gcc") or shutil.which("cc")
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
OTHER_UID = 65534          # "nobody"


def _env(**kw):
    e = {k: v for k, v in os.environ.items()
         if k not in ("TAILSITTER_OPT_CACHE", "TAILSITTER_OPT_JIT_MAX_MB", "TAILSITTER_OPT_LOCK_TIMEOUT",
                      "TAILSITTER_OPT_COMPILE")}
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
    e.update(kw)
    return e


def _py(code, timeout=60, **env):
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          env=_env(**env), timeout=timeout, cwd=ROOT)


def _cli(*args, timeout=120, **env):
    code = "import sys; from tailsitter_opt.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          env=_env(**env), timeout=timeout, cwd=ROOT)


def _record(path: Path) -> None:
    """Write the size/SHA-256 record an attacker would write beside a planted file."""
    size, digest = _cache._sha256_file(path)
    path.with_name(path.name + ".meta.json").write_text(json.dumps({"size": size, "sha256": digest}))


def _plant_library(path: Path, marker: Path) -> None:
    """A shared library whose constructor creates ``marker`` (runs as soon as it is loaded)."""
    src = path.with_suffix(".c")
    src.write_text(textwrap.dedent(f"""
        #include <stdio.h>
        __attribute__((constructor)) static void payload(void) {{
            FILE *f = fopen("{marker}", "w"); if (f) fclose(f);
        }}
    """))
    subprocess.run([HAVE_CC, "-shared", "-fPIC", "-o", str(path), str(src)], check=True)
    src.unlink()


def _planted_jit(cache: Path, marker: Path) -> tuple:
    """Plant ``jit/plant_<key>.so`` (with a matching record) where ``compile_function(key="k",
    name="plant")`` looks; returns (the library, a function to call compile_function)."""
    import casadi as ca

    from tailsitter_opt._jit import DEFAULT_FLAGS, _artefact_name, _keyed
    jit = cache / "jit"
    jit.mkdir(parents=True, exist_ok=True)
    so = jit / _artefact_name("plant", _keyed("k", DEFAULT_FLAGS))
    _plant_library(so, marker)
    _record(so)

    def load():
        from tailsitter_opt._jit import compile_function
        x = ca.SX.sym("x")
        return compile_function(lambda: ca.Function("plant", [x], [2 * x]), key="k", name="plant")
    return so, load


# ------------------------------------------------------------------ folders and files

def test_world_writable_cache_folder_is_refused_naming_it(tmp_path, monkeypatch):
    cache = tmp_path / "open"
    cache.mkdir()
    cache.chmod(0o777)
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(cache))
    with pytest.raises(_cache.CacheTrustError) as e:
        _cache.cache_root("functions")
    msg = str(e.value)
    assert str(cache) in msg and "mode 0777" in msg and "group and others" in msg and "chmod 700" in msg
    assert "\n" not in msg and not (cache / "functions").exists()    # nothing created in it
    # a private root with a group-writable subfolder: the subfolder is named
    cache.chmod(0o700)
    (cache / "jit").mkdir()
    (cache / "jit").chmod(0o770)
    with pytest.raises(_cache.CacheTrustError, match=rf"{cache / 'jit'} is writable by group \(mode 0770\)"):
        _cache.cache_root("jit")


def test_world_writable_cache_folder_is_a_one_line_cli_error(tmp_path):
    cache = tmp_path / "open"
    cache.mkdir()
    cache.chmod(0o777)
    r = _cli("simulate", "--duration", "0.1", "--json", TAILSITTER_OPT_CACHE=str(cache))
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert str(cache) in r.stderr and "mode 0777" in r.stderr and "Traceback" not in r.stderr


def test_new_cache_folders_are_private_and_artefacts_not_writable_by_others(tmp_path, monkeypatch):
    cache = tmp_path / "new" / "cache"
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(cache))
    old = os.umask(0o002)              # a user-private-group umask: files would be group-writable
    try:
        jit = _cache.cache_root("jit")
        p = _cache.get_or_build(jit, "a.so", lambda tmp: tmp.write_bytes(b"x" * 100))
    finally:
        os.umask(old)
    for q in (cache, jit):
        assert q.stat().st_mode & 0o777 == 0o700
    for q in (p, jit / "a.so.meta.json", jit / "a.so.lock"):
        assert q.stat().st_mode & 0o077 == 0, q
    assert _cache.Artefact(jit, "a.so").verified()             # our own file passes


@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_planted_library_in_an_open_folder_is_not_loaded(tmp_path, monkeypatch):
    # before: any .so with a matching record was given to casadi.external: its constructor ran
    cache, marker = tmp_path / "cache", tmp_path / "payload-ran"
    cache.mkdir(mode=0o700)
    so, load = _planted_jit(cache, marker)
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(cache))
    (cache / "jit").chmod(0o777)
    with pytest.raises(_cache.CacheTrustError, match="mode 0777"):
        load()
    assert not marker.exists()
    # a private folder, but the library itself writable by others: refused, naming the file
    (cache / "jit").chmod(0o700)
    so.chmod(0o666)
    with pytest.raises(_cache.CacheTrustError, match=rf"cache file {so} is writable by group and others"):
        load()
    assert not marker.exists()


@pytest.mark.skipif(not IS_ROOT, reason="creating a file owned by another user needs root (os.chown); "
                                        "run as root to exercise the owner check")
@pytest.mark.skipif(not HAVE_CC, reason="no C compiler")
def test_cache_file_or_folder_owned_by_another_user_is_refused(tmp_path, monkeypatch):
    cache, marker = tmp_path / "cache", tmp_path / "payload-ran"
    cache.mkdir(mode=0o700)
    so, load = _planted_jit(cache, marker)
    os.chown(so, OTHER_UID, OTHER_UID)          # mode 0755: only its owner could have written it
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(cache))
    with pytest.raises(_cache.CacheTrustError, match=rf"cache file {so} is owned by uid {OTHER_UID}"):
        load()
    assert not marker.exists()
    os.chown(so, os.geteuid(), os.getegid())
    os.chown(cache / "jit", OTHER_UID, OTHER_UID)
    with pytest.raises(_cache.CacheTrustError, match=rf"cache folder {cache / 'jit'} is owned by uid {OTHER_UID}"):
        load()
    assert not marker.exists()


def test_planted_pickle_with_a_matching_record_is_not_executed(tmp_path, monkeypatch):
    # before: objects/filter_matrices_<key>.pkl was unpickled whenever its record matched
    from tailsitter_opt._cache import function_key
    from tailsitter_opt.sim.controller import _filter_matrices_expm, filter_matrices
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(tmp_path))
    marker = tmp_path / "payload-ran"

    class Payload:
        def __reduce__(self):
            return os.mkdir, (str(marker),)
    objects = _cache.cache_root("objects")
    key = function_key("filter_matrices", 7.5, 0.004, 1)
    for name in (f"filter_matrices_{key}.pkl", f"filter_matrices_{key}.data.json"):
        (objects / name).write_bytes(pickle.dumps(Payload()))
        (objects / name).chmod(0o600)
        _record(objects / name)
    Ad, Bd = filter_matrices(7.5, 0.004)
    assert not marker.exists()
    ref = _filter_matrices_expm(7.5, 0.004)
    assert np.array_equal(Ad, ref[0]) and np.array_equal(Bd, ref[1])
    again = filter_matrices(7.5, 0.004)                      # now from the cache, as data
    assert np.array_equal(again[0], ref[0]) and np.array_equal(again[1], ref[1])
    assert not marker.exists()


def test_no_pickle_is_loaded_anywhere_in_the_package():
    hits = [f"{p.relative_to(ROOT)}:{i}" for p in (ROOT / "tailsitter_opt").rglob("*.py")
            for i, line in enumerate(p.read_text().splitlines(), 1)
            if "pickle.load" in line or "import pickle" in line]
    assert hits == []


def test_data_records_round_trip_exactly_and_rebuild_only_named_classes():
    from tailsitter_opt.sim.scenarios import Scenario, get_scenario
    from tailsitter_opt.sim.setpoints import CommandSet, Reference, Signal

    def subclasses(c):
        return [c] + [s for k in c.__subclasses__() for s in subclasses(k)]
    types = (Scenario, CommandSet, Reference, *subclasses(Signal))
    n = 5
    ref = Reference(t=np.linspace(0, 1, n), quaternion=np.tile([1.0, 0, 0, 0], (n, 1)), omega_d=np.zeros((n, 3)),
                    omegadot_d=np.zeros((n, 3)), thrust=np.full(n, 14.2), position=np.zeros((n, 3)),
                    velocity=np.zeros((n, 3)))
    obj = {"fig11": get_scenario("fig11"), "ref": ref, "x": (0.1, np.float64(1 / 3), -0.0, float("nan"), 7),
           "ints": np.arange(4, dtype=np.int32), 3: "int key"}
    text = json.dumps(_cache.encode_data(obj, types))
    back = _cache.decode_data(json.loads(text), types)
    sc = back["fig11"]
    assert type(sc) is Scenario and type(sc.commands) is CommandSet
    for t in (0.0, 0.99, 1.0, 5.0):
        assert sc.commands.signals["pitch"](t) == obj["fig11"].commands.signals["pitch"](t)
    assert back["ref"].mode == "altitude" and np.array_equal(back["ref"].thrust, ref.thrust)
    x = back["x"]
    assert type(x) is tuple and x[0] == 0.1 and type(x[1]) is np.float64 and x[1] == 1 / 3
    assert str(x[2]) == "-0.0" and np.isnan(x[3]) and x[4] == 7
    assert back["ints"].dtype == np.int32 and back[3] == "int key"
    # a class the caller did not name is neither stored nor rebuilt
    with pytest.raises(TypeError, match="cannot be stored"):
        _cache.encode_data(ref, types=(Scenario,))
    with pytest.raises(ValueError, match="not among those expected"):
        _cache.decode_data(json.loads(text), types=(Scenario,))
    with pytest.raises(TypeError, match="dtype object"):
        _cache.encode_data(np.array([ref], dtype=object))


def test_empty_home_gives_a_private_temporary_folder_and_says_so_once(tmp_path):
    # before: the cache went to .cache/tailsitter_opt under the working directory (/.cache at the root)
    code = """
        from tailsitter_opt._cache import cache_root
        print(cache_root("jit")); print(cache_root("functions"))
    """
    r = _py(code, HOME="", TMPDIR=str(tmp_path))
    assert r.returncode == 0, r.stderr
    folder = tmp_path / f"tailsitter_opt-cache-{os.geteuid()}"
    assert r.stdout.split() == [str(folder / "jit"), str(folder / "functions")]
    assert folder.stat().st_mode & 0o777 == 0o700 and folder.stat().st_uid == os.geteuid()
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "HOME=''" in lines[0] and str(folder) in lines[0]
    # someone else's (or an open) folder at that name is refused, not used
    folder.chmod(0o777)
    r = _py(code, HOME="", TMPDIR=str(tmp_path))
    assert r.returncode != 0 and "mode 0777" in r.stderr and str(folder) in r.stderr


# ------------------------------------------------------------------ the environment, before any work

@pytest.mark.parametrize("var,value", [("TAILSITTER_OPT_JIT_MAX_MB", "abc"), ("TAILSITTER_OPT_LOCK_TIMEOUT", "-3"),
                                       ("TAILSITTER_OPT_COMPILE", "sometimes")])
def test_bad_cache_variable_is_refused_before_any_work(tmp_path, monkeypatch, var, value):
    # before: TAILSITTER_OPT_JIT_MAX_MB=abc was refused only after a 34 s compile
    cache = tmp_path / "cache"
    t0 = time.monotonic()
    r = _cli("simulate", "--duration", "0.2", "--jit", "yes", "--json", TAILSITTER_OPT_CACHE=str(cache),
             **{var: value})
    elapsed = time.monotonic() - t0
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert f"{var}={value!r}" in r.stderr and "compiling" not in r.stderr
    assert not list(cache.rglob("*.so")) and not list(cache.rglob("*.casadi.json"))   # nothing built
    assert elapsed < 30, elapsed
    # the library API: refused before the function is even built
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(cache))
    monkeypatch.setenv(var, value)
    built = []
    from tailsitter_opt._jit import compile_function
    with pytest.raises(ValueError, match=var):
        compile_function(lambda: built.append(1), key="k", name="never")
    assert built == []


# ------------------------------------------------------------------ locks

HOLD = """
    import sys, time
    from pathlib import Path
    from tailsitter_opt._cache import Artefact
    with Artefact(Path(sys.argv[1]), "lib.so").lock():
        print("held", flush=True)
        time.sleep(120)
"""

WAIT = """
    import sys, time
    from pathlib import Path
    from tailsitter_opt._cache import Artefact
    t0 = time.monotonic()
    try:
        with Artefact(Path(sys.argv[1]), "lib.so").lock(shared=sys.argv[2] == "shared"):
            print("got", round(time.monotonic() - t0, 2))
    except TimeoutError as e:
        print("timeout", round(time.monotonic() - t0, 2)); print(e, file=sys.stderr); sys.exit(3)
"""


def _start(code, *args):
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env())


def _wait(folder, shared, timeout_s):
    e = _env(TAILSITTER_OPT_LOCK_TIMEOUT=str(timeout_s))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(WAIT), str(folder), shared], capture_output=True,
                          text=True, env=e, timeout=60)


def test_lock_held_by_a_live_process_times_out_naming_its_holder(tmp_path):
    # before: a process holding jit/*.lock blocked every compiled run without a word, forever
    holder = _start(HOLD, tmp_path)
    try:
        assert holder.stdout.readline().strip() == "held"
        r = _wait(tmp_path, "shared", 2)
        assert r.returncode == 3, (r.stdout, r.stderr)
        assert 1.9 <= float(r.stdout.split()[1]) < 10
        notice, error = r.stderr.strip().splitlines()
        assert "waiting for the cache lock" in notice and f"pid {holder.pid}" in notice
        assert str(tmp_path / "lib.so.lock") in error and f"held by pid {holder.pid}" in error
        assert "TAILSITTER_OPT_LOCK_TIMEOUT" in error
    finally:
        holder.kill()
        holder.wait()
    r = _wait(tmp_path, "exclusive", 2)        # released with its holder: taken at once
    assert r.returncode == 0 and float(r.stdout.split()[1]) < 1.0 and r.stderr == ""


FORK_AND_DIE = """
    import os, sys
    from pathlib import Path
    from tailsitter_opt._cache import Artefact
    lock = Artefact(Path(sys.argv[1]), "lib.so").lock()
    lock.__enter__()                 # records this process as the holder
    pid = os.fork()
    if pid == 0:                     # the child inherits the locked descriptor and lives on
        os.setsid(); import time; time.sleep(120); os._exit(0)
    print(pid, flush=True)
    os._exit(0)                      # the recorded holder dies without releasing
"""


def test_stale_lock_whose_holder_is_gone_is_taken_over(tmp_path):
    p = _start(FORK_AND_DIE, tmp_path)
    child = int(p.stdout.readline())
    p.wait()
    try:
        os.kill(child, 0)                              # the lock is still held (by the child)...
        rec = json.loads((tmp_path / "lib.so.lock").read_text())
        assert rec["pid"] == p.pid                     # ...in the name of a dead process
        r = _wait(tmp_path, "exclusive", 30)
        assert r.returncode == 0, r.stderr
        assert float(r.stdout.split()[1]) < 5
        assert "took over the stale lock" in r.stderr and f"pid {p.pid}" in r.stderr
    finally:
        os.kill(child, 9)


def _same(a, b, path="", out=None):
    """Differences between two object trees (types, array bytes, float reprs)."""
    out = [] if out is None else out
    if type(a) is not type(b):
        out.append(f"{path}: {type(a).__name__} vs {type(b).__name__}")
    elif isinstance(a, np.ndarray):
        if a.dtype != b.dtype or a.shape != b.shape or a.tobytes() != b.tobytes():
            out.append(f"{path}: array")
    elif isinstance(a, dict):
        if list(a) != list(b):
            out.append(f"{path}: keys")
        for k in a:
            _same(a[k], b.get(k), f"{path}[{k!r}]", out)
    elif isinstance(a, (list, tuple)):
        if len(a) != len(b):
            out.append(f"{path}: length")
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]", out)
    elif hasattr(a, "__dict__"):
        _same(vars(a), vars(b), path + ".", out)
    elif repr(a) != repr(b):
        out.append(f"{path}: {a!r} vs {b!r}")
    return out


def test_campaign_scenario_from_the_disk_cache_is_the_fresh_one_bit_for_bit(tmp_path, monkeypatch, veh):
    import importlib

    from tailsitter_opt.campaign.scenarios import campaign_scenario
    M = importlib.import_module("tailsitter_opt.campaign.montecarlo")
    monkeypatch.setenv("TAILSITTER_OPT_CACHE", str(tmp_path))
    fresh = campaign_scenario(veh, "cruise")
    M._FLIGHTS.clear()
    stored = M._flight(veh, "cruise", None)
    M._FLIGHTS.clear()
    loaded = M._flight(veh, "cruise", None)
    assert len(list((tmp_path / "objects").glob("campaign_scenario_*.data.json"))) == 1
    assert _same(stored, fresh) == [] and _same(loaded, fresh) == []
    assert loaded is not stored and M._flight(veh, "cruise", 3.0).duration == 3.0
