"""The package's disk cache and its atomic file writes.

The cache folder is ``$TAILSITTER_OPT_CACHE`` or ``~/.cache/tailsitter_opt``.  Every artefact in
it (a compiled ``.so``, a serialized ``casadi.Function``) is

* written atomically: into a temporary file in the same folder, then ``os.replace``d onto its
  name, so no reader ever sees half a file;
* recorded beside it in ``NAME.meta.json`` (size in bytes and SHA-256), and verified against that
  record before it is handed out: a truncated or altered artefact is rebuilt, never loaded (a
  truncated shared library given to ``casadi.external`` kills the process with SIGBUS);
* built under an exclusive file lock (``fcntl.flock`` on ``NAME.lock``), so concurrent runs on an
  empty or damaged cache build it once and the others wait and load it;
* stamped when used (its modification time is set to the time of its last verified use), so a
  size-capped folder can drop the least recently used first.

The compiled libraries (``jit/``) are capped: when a new one is stored and the folder's libraries
add up to more than ``$TAILSITTER_OPT_JIT_MAX_MB`` megabytes (default :data:`JIT_MAX_MB`), the least
recently used are removed (:func:`evict_lru`) until they fit.  A library another process is loading
right then (it holds the library's lock shared, see :meth:`Artefact.shared`) is skipped; one that
is already loaded stays usable (a removed file stays mapped in the processes using it), and one
removed is simply compiled again when it is next needed.

The atomic-write helpers (:func:`atomic_path`, :func:`atomic_write_bytes`) are used by the command
line for every output file as well.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import pickle
import secrets
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["ENV_VAR", "cache_root", "atomic_path", "atomic_write_bytes", "Artefact", "get_or_build",
           "cached_function", "cached_functions", "cached_build", "cached_pickle", "function_key", "content_digest",
           "prune", "temp_sibling",
           "evict_lru", "jit_max_bytes", "source_digest", "JIT_MAX_ENV", "JIT_MAX_MB"]

#: environment variable naming the cache folder
ENV_VAR = "TAILSITTER_OPT_CACHE"
#: environment variable capping the compiled libraries (``jit/``) in megabytes
JIT_MAX_ENV = "TAILSITTER_OPT_JIT_MAX_MB"
#: default cap of ``jit/`` [MB] (a compiled rollout is 0.3-0.8 MB)
JIT_MAX_MB = 256.0


def cache_root(sub: str | None = None) -> Path:
    """The cache folder (created if missing), or its subfolder ``sub``.

    Raises
    ------
    ValueError
        If the folder cannot be used (it is a file, or cannot be created); the message names
        ``TAILSITTER_OPT_CACHE``.
    """
    env = os.environ.get(ENV_VAR)
    root = Path(env).expanduser() if env else Path.home() / ".cache" / "tailsitter_opt"
    p = root / sub if sub else root
    where = f"{ENV_VAR}={env}" if env else f"the cache folder {root} (set {ENV_VAR} to move it)"
    for q in (root, p):
        if q.exists() and not q.is_dir():
            raise ValueError(f"{where}: {q} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{where}: cannot create {p} ({e.strerror or e})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{where}: {p} is not writable")
    return p


def temp_sibling(target: Path) -> Path:
    """A fresh hidden name in ``target``'s folder with ``target``'s suffix (so writers that infer
    the format from the suffix, e.g. ``savefig``, behave as for the target).

    Parameters
    ----------
    target : Path
        The file the temporary one will replace.
    """
    return target.with_name(f".{target.stem}.{secrets.token_hex(4)}.part{target.suffix}")


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success it replaces ``target`` atomically, on
    any exception (or interrupt) it is removed and ``target`` is left as it was.

    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "a.txt") as tmp:
    ...     _ = tmp.write_text("done")
    >>> (d / "a.txt").read_text()
    'done'
    """
    target = Path(target)
    tmp = temp_sibling(target)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_bytes(target: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``target`` atomically (temporary file, fsync, ``os.replace``)."""
    target = Path(target)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return target


def _sha256_file(path: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    n = 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            n += len(block)
    return n, h.hexdigest()


class Artefact:
    """One named file in a cache folder, with its ``.meta.json`` record and its ``.lock``."""

    def __init__(self, folder: Path, name: str):
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"cache artefact name must be a plain file name, got {name!r}")
        self.folder = Path(folder)
        self.path = self.folder / name
        self.meta_path = self.folder / f"{name}.meta.json"
        self.lock_path = self.folder / f"{name}.lock"

    def verified(self) -> bool:
        """True if the file exists and its size and SHA-256 match the record beside it (the file is
        then stamped as used now, see :func:`evict_lru`)."""
        try:
            meta = json.loads(self.meta_path.read_text())
            size, digest = int(meta["size"]), str(meta["sha256"])
            if self.path.stat().st_size != size:
                return False
            ok = _sha256_file(self.path) == (size, digest)
        except (OSError, ValueError, KeyError, TypeError):
            return False
        if ok:
            with contextlib.suppress(OSError):   # a read-only cache still serves
                os.utime(self.path)
        return ok

    def store_from(self, tmp: Path) -> None:
        """Move the finished file ``tmp`` (in the same folder) into place and record it."""
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        size, digest = _sha256_file(tmp)
        # drop the old record, move the file into place, then write its record: a reader sees
        # either no record (missing) or a record matching the file it describes
        with contextlib.suppress(OSError):
            self.meta_path.unlink()
        os.replace(tmp, self.path)
        atomic_write_bytes(self.meta_path, json.dumps({"size": size, "sha256": digest}).encode())
        if self.folder.name == "jit":
            evict_lru(self.folder, jit_max_bytes(), keep=(self.path.name,))

    def discard(self) -> None:
        """Remove the file and its record (a damaged artefact)."""
        for q in (self.meta_path, self.path):
            with contextlib.suppress(OSError):
                q.unlink()

    @contextlib.contextmanager
    def lock(self, shared: bool = False) -> Iterator[None]:
        """Hold an exclusive lock on this artefact (blocks while another process builds it), or a
        shared one (``shared=True``: while loading it; :func:`evict_lru` skips it meanwhile)."""
        import fcntl
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
            yield
        finally:
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def shared(self):
        """``lock(shared=True)``: hold while verifying and loading the artefact."""
        return self.lock(shared=True)

    def try_discard(self) -> bool:
        """Remove the artefact if no other process holds its lock (else leave it): True if removed."""
        import fcntl
        try:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError:
            return False
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                return False
            self.discard()
            return True
        finally:
            os.close(fd)      # closing releases the lock (the lock file stays: others may hold it open)


def get_or_build(folder: Path, name: str, build: Callable[[Path], None]) -> Path:
    """The verified artefact ``folder/name``, built by ``build(tmp_path)`` if missing or damaged.

    ``build`` writes the artefact's bytes to the path it is given (a temporary file in the same
    folder); it runs under the artefact's lock, at most once across concurrent processes.
    """
    art = Artefact(folder, name)
    if art.verified():
        return art.path
    with art.lock():
        if art.verified():  # another process built it while we waited
            return art.path
        art.discard()
        tmp = temp_sibling(art.path)
        try:
            build(tmp)
            if not tmp.is_file():
                raise RuntimeError(f"cache: building {name} produced no file")
            art.store_from(tmp)
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()
    return art.path


# ---------------------------------------------------------------- serialized casadi.Functions

def content_digest(o) -> str:
    """SHA-256 of a canonical form of ``o`` (dicts, sequences, numpy arrays, numbers, strings,
    dataclasses, bytes); numbers by their exact binary value."""
    h = hashlib.sha256()
    _feed(h, o)
    return h.hexdigest()


def _feed(h, o) -> None:
    import numpy as np  # on use: cli/_common imports this module for every command (LAZY_IMPORTS)
    if isinstance(o, dict):
        h.update(b"{")
        for k in sorted(o, key=repr):
            _feed(h, k)
            _feed(h, o[k])
        h.update(b"}")
    elif isinstance(o, (list, tuple)):
        h.update(b"[")
        for v in o:
            _feed(h, v)
        h.update(b"]")
    elif isinstance(o, np.ndarray):
        a = np.ascontiguousarray(o)
        h.update(f"nd{a.dtype.str}{a.shape}".encode() + a.tobytes())
    elif isinstance(o, (bytes, bytearray)):
        h.update(b"b%d:" % len(o) + bytes(o))
    elif isinstance(o, float):
        h.update(b"f" + np.float64(o).tobytes())
    elif dataclasses.is_dataclass(o) and not isinstance(o, type):
        h.update(type(o).__qualname__.encode())
        _feed(h, {f.name: getattr(o, f.name) for f in dataclasses.fields(o)})
    else:
        r = repr(o).encode()
        h.update(b"r%d:" % len(r) + r)


def function_key(*parts) -> str:
    """A short hex key for a cached Function: the package and CasADi versions plus ``parts``
    (e.g. the vehicle file's content, the effects' reprs, the settings)."""
    import casadi as ca  # on use (LAZY_IMPORTS)
    version = getattr(sys.modules.get("tailsitter_opt"), "__version__", "unknown")
    return content_digest([version, ca.__version__, *parts])[:24]


#: serialized Functions kept per name (oldest dropped first): about 1 MB each for the model
MAX_ENTRIES = 32


def jit_max_bytes() -> int:
    """The cap of the compiled libraries in bytes (``$TAILSITTER_OPT_JIT_MAX_MB``, default
    :data:`JIT_MAX_MB`); raises ValueError naming the variable when it is not a positive number."""
    raw = os.environ.get(JIT_MAX_ENV)
    if raw is None or raw.strip() == "":
        return int(JIT_MAX_MB * 1e6)
    try:
        mb = float(raw)
    except ValueError:
        mb = float("nan")
    if not (mb > 0 and mb < float("inf")):
        raise ValueError(f"{JIT_MAX_ENV}={raw!r}: expected a positive number of megabytes")
    return int(mb * 1e6)


def evict_lru(folder: Path, max_bytes: int, pattern: str = "*.so", keep=()) -> list:
    """Remove the least recently used artefacts matching ``pattern`` (by their use stamp, the file's
    modification time) until those left add up to at most ``max_bytes``.

    Artefacts named in ``keep`` and those another process holds locked (being built or loaded) are
    not removed; one process evicts at a time (others wait their turn).  Returns the names removed.
    """
    import fcntl
    folder = Path(folder)
    try:
        fd = os.open(folder / ".evict.lock", os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return []
    removed = []
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)       # one evicting process at a time
        files = []
        for f in folder.glob(pattern):
            with contextlib.suppress(OSError):
                st = f.stat()
                files.append((st.st_mtime, st.st_size, f.name))
        total = sum(sz for _, sz, _ in files)
        for _, size, name in sorted(files):  # oldest use first
            if total <= max_bytes:
                break
            if name in keep:
                continue
            if Artefact(folder, name).try_discard():
                total -= size
                removed.append(name)
    finally:
        os.close(fd)
    return removed


def source_digest(*folders) -> str:
    """SHA-256 of the ``*.py`` files of ``folders`` (names and bytes), computed once per process."""
    key = tuple(str(Path(f).resolve()) for f in folders)
    if key not in _SOURCE_DIGESTS:
        h = hashlib.sha256()
        for d in key:
            for f in sorted(Path(d).glob("*.py")):
                h.update(f.name.encode() + f.read_bytes())
        _SOURCE_DIGESTS[key] = h.hexdigest()
    return _SOURCE_DIGESTS[key]


_SOURCE_DIGESTS: dict = {}


def cached_pickle(name: str, key: str, build: Callable[[], object]) -> tuple[object, bool]:
    """A picklable object stored under ``name``/``key`` in the cache's ``objects/`` folder, or
    ``build()`` stored there first.  Returns ``(object, loaded)``; the same fallbacks as
    :func:`cached_functions` (no usable default folder: just ``build()``)."""
    try:
        folder = cache_root("objects")
    except ValueError:
        if os.environ.get(ENV_VAR):
            raise
        return build(), False
    built = []

    def _write(tmp: Path) -> None:
        built.append(build())
        tmp.write_bytes(pickle.dumps(built[0], protocol=pickle.HIGHEST_PROTOCOL))

    path = get_or_build(folder, f"{name}_{key}.pkl", _write)
    if built:
        prune(folder, f"{name}_*.pkl", keep=MAX_ENTRIES)
        return built[0], False
    try:
        return pickle.loads(path.read_bytes()), True
    except Exception:   # verified but unreadable here (e.g. a class changed): rebuild
        Artefact(folder, path.name).discard()
        return build(), False


def prune(folder: Path, pattern: str, keep: int) -> None:
    """Drop all but the ``keep`` most recently written artefacts matching ``pattern``.

    Safe beside other processes pruning the same folder: a file that vanishes between the listing
    and its ``stat`` (another process dropped it) is skipped, not an error."""
    dated = []
    for f in Path(folder).glob(pattern):
        try:
            dated.append((f.stat().st_mtime, f))
        except FileNotFoundError:
            continue
    dated.sort(key=lambda mf: mf[0], reverse=True)
    for _, f in dated[keep:]:
        Artefact(f.parent, f.name).discard()


def cached_functions(name: str, key: str, build: Callable[[], dict]) -> tuple[dict, bool]:
    """The ``casadi.Function`` objects stored under ``name``/``key`` in the cache (serialized form), or
    ``build()`` (a dict name -> Function) stored there first.

    Returns ``(functions, loaded)``: ``loaded`` is True when they came from the disk cache.  A
    damaged file is rebuilt (size and SHA-256 checked first); a file this CasADi cannot read is
    replaced.  Without ``TAILSITTER_OPT_CACHE`` set, an unusable default folder means no cache
    (``build()`` alone); an explicitly given unusable folder is an error naming the variable.
    """
    import casadi as ca  # on use (LAZY_IMPORTS)
    try:
        folder = cache_root("functions")
    except ValueError:
        if os.environ.get(ENV_VAR):
            raise
        return build(), False
    built = {}

    def _write(tmp: Path) -> None:
        built.update(build())
        tmp.write_text(json.dumps({k: f.serialize() for k, f in built.items()}))

    path = get_or_build(folder, f"{name}_{key}.casadi.json", _write)
    if built:
        prune(folder, f"{name}_*.casadi.json", keep=MAX_ENTRIES)
        return built, False
    try:
        stored = json.loads(path.read_text())
        return {k: ca.Function.deserialize(v) for k, v in stored.items()}, True
    except (RuntimeError, OSError, ValueError, AttributeError):  # verified but unreadable here
        Artefact(folder, path.name).discard()
        return build(), False


def cached_function(name: str, key: str, build: Callable[[], object]):
    """One ``casadi.Function`` through :func:`cached_functions`."""
    return cached_functions(name, key, lambda: {"f": build()})[0]["f"]


class _NotOnlyFunctions(Exception):
    pass


def cached_build(obj, name: str, key: str | None, build: Callable[[], None]) -> bool:
    """Run ``build()``, which sets ``casadi.Function`` attributes on ``obj``, or set them from the disk
    cache (stored under ``name``/``key`` by an earlier run).  Returns True if they were loaded.

    Only a build that sets nothing but Functions is stored (anything else would be missing when
    loaded); ``key`` None: just ``build()``.
    """
    import casadi as ca  # on use (LAZY_IMPORTS)
    if key is None:
        build()
        return False
    before = dict(vars(obj))

    def run() -> dict:
        build()
        new = {k: v for k, v in vars(obj).items() if k not in before or before[k] is not v}
        if not all(isinstance(v, ca.Function) for v in new.values()):
            raise _NotOnlyFunctions
        return new
    try:
        fns, loaded = cached_functions(name, key, run)
    except _NotOnlyFunctions:
        return False         # built (attributes set) but not storable
    for k, f in fns.items():
        setattr(obj, k, f)
    return loaded
