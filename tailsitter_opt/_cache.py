"""The package's disk cache and its atomic file writes.

The cache folder is ``$TAILSITTER_OPT_CACHE`` or ``~/.cache/tailsitter_opt``.  Every artefact in
it (a compiled ``.so``, a serialized ``casadi.Function``) is

* written atomically: into a temporary file in the same folder, then ``os.replace``d onto its
  name, so no reader ever sees half a file;
* recorded beside it in ``NAME.meta.json`` (size in bytes and SHA-256), and verified against that
  record before it is handed out: a truncated or altered artefact is rebuilt, never loaded (a
  truncated shared library given to ``casadi.external`` kills the process with SIGBUS);
* built under an exclusive file lock (``fcntl.flock`` on ``NAME.lock``), so concurrent runs on an
  empty or damaged cache build it once and the others wait and load it.

The atomic-write helpers (:func:`atomic_path`, :func:`atomic_write_bytes`) are used by the command
line for every output file as well.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["ENV_VAR", "cache_root", "atomic_path", "atomic_write_bytes", "Artefact", "get_or_build",
           "cached_function", "cached_functions", "function_key", "content_digest", "prune"]

#: environment variable naming the cache folder
ENV_VAR = "TAILSITTER_OPT_CACHE"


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


def _tmp_name(target: Path) -> Path:
    """A fresh hidden name in ``target``'s folder with ``target``'s suffix (so writers that infer
    the format from the suffix, e.g. ``savefig``, behave as for the target)."""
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
    tmp = _tmp_name(target)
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
        """True if the file exists and its size and SHA-256 match the record beside it."""
        try:
            meta = json.loads(self.meta_path.read_text())
            size, digest = int(meta["size"]), str(meta["sha256"])
            if self.path.stat().st_size != size:
                return False
            return _sha256_file(self.path) == (size, digest)
        except (OSError, ValueError, KeyError, TypeError):
            return False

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

    def discard(self) -> None:
        """Remove the file and its record (a damaged artefact)."""
        for q in (self.meta_path, self.path):
            with contextlib.suppress(OSError):
                q.unlink()

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold an exclusive lock on this artefact (blocks while another process builds it)."""
        import fcntl
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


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
        tmp = _tmp_name(art.path)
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
    import dataclasses

    import numpy as np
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
    import sys

    import casadi as ca
    version = getattr(sys.modules.get("tailsitter_opt"), "__version__", "unknown")
    return content_digest([version, ca.__version__, *parts])[:24]


#: serialized Functions kept per name (oldest dropped first): about 1 MB each for the model
MAX_ENTRIES = 32


def prune(folder: Path, pattern: str, keep: int) -> None:
    """Drop all but the ``keep`` most recently written artefacts matching ``pattern``."""
    files = sorted(Path(folder).glob(pattern), key=lambda q: q.stat().st_mtime, reverse=True)
    for f in files[keep:]:
        Artefact(f.parent, f.name).discard()


def cached_functions(name: str, key: str, build: Callable[[], dict]) -> tuple[dict, bool]:
    """The ``casadi.Function`` objects stored under ``name``/``key`` in the cache (serialized form), or
    ``build()`` (a dict name -> Function) stored there first.

    Returns ``(functions, loaded)``: ``loaded`` is True when they came from the disk cache.  A
    damaged file is rebuilt (size and SHA-256 checked first); a file this CasADi cannot read is
    replaced.  Without ``TAILSITTER_OPT_CACHE`` set, an unusable default folder means no cache
    (``build()`` alone); an explicitly given unusable folder is an error naming the variable.
    """
    import casadi as ca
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
