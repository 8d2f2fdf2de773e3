"""The package's disk cache and its atomic file writes.

The cache folder is ``$TAILSITTER_OPT_CACHE`` or ``~/.cache/tailsitter_opt`` (with ``HOME`` empty or
not an absolute path: ``<temporary folder>/tailsitter_opt-cache-<uid>``, said once on stderr).  Every
artefact in it (a compiled ``.so``, a serialized ``casadi.Function``, a data record) is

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

What the cache trusts
---------------------
The size and SHA-256 record only catches damage: whoever can write a file in the cache can also
write its record.  And two of the artefact kinds run code when loaded: a compiled library (its
constructors run when ``casadi.external`` opens it) and a serialized ``casadi.Function`` (one that
contains an external function opens the shared library it names).  So the cache trusts exactly
*the current user's own private folder*:

* the cache folder and each subfolder used (``jit/``, ``functions/``, ``objects/``) must be owned
  by the current (effective) user and not writable by group or others; otherwise every use is
  refused with a one-line :class:`CacheTrustError` naming the folder, what is wrong (owner or
  mode) and the fix (``chmod 700`` it, remove it, or set ``TAILSITTER_OPT_CACHE`` elsewhere);
* each artefact is checked again just before it is verified and loaded: a regular file (not a
  symbolic link) owned by the current user and not writable by group or others, else the same
  error naming the file;
* the folders are created with mode 0700 and the artefacts stored with mode 0600, whatever the
  umask;
* nothing in the cache is unpickled: the data records (``objects/*.data.json``: gain schedules, filter
  coefficients, campaign scenarios) are JSON with numeric arrays as raw bytes and a dtype (numeric
  kinds only), and objects are rebuilt only as instances of the classes the caller names, by
  setting their fields (no constructor, no method, no import runs).

A library or serialized Function in a folder that passes these checks is loaded as it is: anyone
who could write there can already run code as this user.  Sharing one cache between users is not
supported (each user needs a folder of their own).

Locks
-----
A process that waits for an artefact's lock for more than :data:`LOCK_NOTICE_S` seconds says once on
stderr which lock it waits for and who holds it (the holder's pid, host and start time, written
in the lock file while it holds it exclusively).  A lock held although the process recorded in it
is gone (its descriptor was inherited by a child that lives on) is stale: it is taken over (the
lock file is replaced), with one line on stderr.  After ``$TAILSITTER_OPT_LOCK_TIMEOUT`` seconds
(default :data:`LOCK_TIMEOUT_S`) the wait ends with :class:`CacheLockTimeout` naming the lock file
and its holder.

The environment (``TAILSITTER_OPT_CACHE``, ``TAILSITTER_OPT_JIT_MAX_MB``,
``TAILSITTER_OPT_LOCK_TIMEOUT``, ``TAILSITTER_OPT_COMPILE``) is checked by
:func:`check_environment` before any use of the cache (and by the command line before any work).

The atomic-write helpers (:func:`atomic_path`, :func:`atomic_write_bytes`) are used by the command
line for every output file as well.
"""
from __future__ import annotations

import base64
import contextlib
import dataclasses
import hashlib
import json
import os
import secrets
import socket
import stat
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["ENV_VAR", "cache_root", "atomic_path", "atomic_write_bytes", "Artefact", "get_or_build",
           "cached_function", "cached_functions", "cached_build", "cached_data", "encode_data", "decode_data",
           "function_key", "content_digest",
           "prune", "temp_sibling", "check_environment", "CacheTrustError", "CacheLockTimeout",
           "evict_lru", "jit_max_bytes", "lock_timeout", "source_digest", "JIT_MAX_ENV", "JIT_MAX_MB",
           "LOCK_TIMEOUT_ENV", "LOCK_TIMEOUT_S", "LOCK_NOTICE_S", "COMPILE_ENV", "COMPILE_POLICIES"]

#: environment variable naming the cache folder
ENV_VAR = "TAILSITTER_OPT_CACHE"
#: environment variable capping the compiled libraries (``jit/``) in megabytes
JIT_MAX_ENV = "TAILSITTER_OPT_JIT_MAX_MB"
#: default cap of ``jit/`` [MB] (a compiled rollout is 0.3-0.8 MB)
JIT_MAX_MB = 256.0
#: environment variable bounding the wait for an artefact's lock [s]
LOCK_TIMEOUT_ENV = "TAILSITTER_OPT_LOCK_TIMEOUT"
#: default bound of the wait for a lock [s]: well above the longest build (a rollout compiles in
#: 5-40 s on a loaded 2-core machine)
LOCK_TIMEOUT_S = 600.0
#: a wait for a lock longer than this [s] is announced on stderr (with the holder)
LOCK_NOTICE_S = 10.0
#: environment variable choosing when the analysis compiles (read by
#: :func:`tailsitter_opt.analysis.compiled.compile_policy`; checked here with the others)
COMPILE_ENV = "TAILSITTER_OPT_COMPILE"
COMPILE_POLICIES = ("auto", "always", "never")

_PRIVATE_DIR = 0o700
_PRIVATE_FILE = 0o600


class CacheTrustError(ValueError):
    """A cache folder or file the cache does not trust (owned by another user, writable by others)."""


class CacheLockTimeout(TimeoutError):
    """An artefact's lock was held by another process for longer than the bound."""


def _positive_env(name: str, default: float, unit: str) -> float:
    raw = os.environ.get(name)
    if raw is None or raw.strip() == "":
        return default
    try:
        v = float(raw)
    except ValueError:
        v = float("nan")
    if not (v > 0 and v < float("inf")):
        raise ValueError(f"{name}={raw!r}: expected a positive number of {unit}")
    return v


def compile_policy_from_env() -> str:
    """``$TAILSITTER_OPT_COMPILE`` checked: one of :data:`COMPILE_POLICIES` (default "auto")."""
    env = os.environ.get(COMPILE_ENV, "auto").strip().lower() or "auto"
    if env not in COMPILE_POLICIES:
        raise ValueError(f"{COMPILE_ENV}={env!r}: expected one of {', '.join(COMPILE_POLICIES)}")
    return env


def check_environment() -> None:
    """Check every cache and compiler variable of the environment; raises ValueError naming the
    first bad one and its value (before any work: a bad cap used to be refused after the compile)."""
    raw = os.environ.get(ENV_VAR)
    if raw is not None and raw != "" and raw.strip() == "":
        raise ValueError(f"{ENV_VAR}={raw!r}: expected a folder path (unset it for the default)")
    jit_max_bytes()
    lock_timeout()
    compile_policy_from_env()


def lock_timeout() -> float:
    """The bound of a wait for a lock [s] (``$TAILSITTER_OPT_LOCK_TIMEOUT``, default
    :data:`LOCK_TIMEOUT_S`); raises ValueError naming the variable when it is not a positive number."""
    return _positive_env(LOCK_TIMEOUT_ENV, LOCK_TIMEOUT_S, "seconds")


_NOTICES: set = set()


def _notice_once(msg: str) -> None:
    if msg not in _NOTICES:
        _NOTICES.add(msg)
        print(f"tailsitter-opt: {msg}", file=sys.stderr, flush=True)


def _default_root() -> Path:
    """``~/.cache/tailsitter_opt``; with ``HOME`` empty or relative (or no home at all), a private
    folder in the temporary folder (said once on stderr)."""
    home = os.environ.get("HOME")
    base = None
    if home is None:
        with contextlib.suppress(RuntimeError, KeyError):
            base = Path.home()
    elif os.path.isabs(home):
        base = Path(home)
    if base is not None:
        return base / ".cache" / "tailsitter_opt"
    root = Path(tempfile.gettempdir()) / f"tailsitter_opt-cache-{os.geteuid()}"
    why = "no home folder" if home is None else f"HOME={home!r} is not an absolute path"
    _notice_once(f"{why}: the disk cache is in {root} (private to you; set {ENV_VAR} to choose)")
    return root


def _owner_name(uid: int) -> str:
    try:
        import pwd
        return f"uid {uid} ({pwd.getpwuid(uid).pw_name})"
    except (ImportError, KeyError):
        return f"uid {uid}"


def _distrust(st: os.stat_result) -> str | None:
    """What is wrong with a folder or file's owner or mode for the cache, or None."""
    me = os.geteuid()
    if st.st_uid != me:
        return f"is owned by {_owner_name(st.st_uid)}, not by you ({_owner_name(me)})"
    bad = st.st_mode & 0o022
    if bad:
        who = " and ".join(w for w, bit in (("group", 0o020), ("others", 0o002)) if bad & bit)
        return f"is writable by {who} (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def _check_folder(p: Path, where: str) -> None:
    try:
        st = os.stat(p)
    except OSError as e:
        raise ValueError(f"{where}: cannot use {p} ({e.strerror or e})") from None
    wrong = _distrust(st)
    if wrong:
        raise CacheTrustError(f"{where}: cache folder {p} {wrong}; the cache loads compiled code from it, so it "
                              f"must be private: run 'chmod 700 {p}' if only you wrote in it, else remove it (it "
                              f"is only a cache), or set {ENV_VAR} to a folder of your own")


def _check_file(p: Path, st: os.stat_result) -> None:
    wrong = "is not a regular file" if not stat.S_ISREG(st.st_mode) else _distrust(st)
    if wrong:
        raise CacheTrustError(f"cache file {p} {wrong}; it is not loaded: remove it (the cache rebuilds it) "
                              f"or set {ENV_VAR} to a folder of your own")


def _mkdir_private(p: Path) -> None:
    if not p.is_dir():
        p.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(FileExistsError):
            p.mkdir(mode=_PRIVATE_DIR)


def cache_root(sub: str | None = None) -> Path:
    """The cache folder (created if missing, mode 0700), or its subfolder ``sub``.

    The environment is checked first (:func:`check_environment`), then the folder and the
    subfolder (see "What the cache trusts" in the module docstring).

    Raises
    ------
    CacheTrustError
        If the folder or subfolder is owned by another user or writable by group or others.
    ValueError
        If a variable is bad or the folder cannot be used (it is a file, or cannot be created); the
        message names ``TAILSITTER_OPT_CACHE`` (or the bad variable).
    """
    check_environment()
    env = os.environ.get(ENV_VAR)
    root = Path(env).expanduser() if env else _default_root()
    p = root / sub if sub else root
    where = f"{ENV_VAR}={env}" if env else f"the cache folder {root} (set {ENV_VAR} to move it)"
    for q in (root, p):
        if q.exists() and not q.is_dir():
            raise ValueError(f"{where}: {q} is a file, not a folder")
    try:
        _mkdir_private(root)
        _check_folder(root, where)
        _mkdir_private(p)
    except OSError as e:
        raise ValueError(f"{where}: cannot create {p} ({e.strerror or e})") from None
    if p != root:
        _check_folder(p, where)
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{where}: {p} is not writable")
    return p


def _usable_root(sub: str) -> Path | None:
    """``cache_root(sub)``, or None when the default folder (no ``TAILSITTER_OPT_CACHE``) cannot be
    created or written: then no cache.  A bad variable or a folder the cache does not trust is
    always an error."""
    check_environment()
    try:
        return cache_root(sub)
    except CacheTrustError:
        raise
    except ValueError:
        if os.environ.get(ENV_VAR):
            raise
        return None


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


def atomic_write_bytes(target: str | Path, data: bytes, mode: int | None = None) -> Path:
    """Write ``data`` to ``target`` atomically (temporary file, fsync, ``os.replace``); ``mode``:
    the file's permission bits (default: as the umask gives)."""
    target = Path(target)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            if mode is not None:
                os.fchmod(fh.fileno(), mode)
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return target


def _sha256_fd(fd: int) -> tuple[int, str]:
    h = hashlib.sha256()
    n = 0
    with os.fdopen(os.dup(fd), "rb") as fh:
        fh.seek(0)
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            n += len(block)
    return n, h.hexdigest()


def _sha256_file(path: Path) -> tuple[int, str]:
    fd = os.open(path, os.O_RDONLY)
    try:
        return _sha256_fd(fd)
    finally:
        os.close(fd)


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
        then stamped as used now, see :func:`evict_lru`).

        Raises :class:`CacheTrustError` if the file is owned by another user, writable by group or
        others, or not a regular file (a symbolic link): it is never loaded then."""
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except FileNotFoundError:
            return False
        except OSError as e:
            if self.path.is_symlink():
                raise CacheTrustError(f"cache file {self.path} is a symbolic link; it is not loaded: remove it "
                                      f"(the cache rebuilds it) or set {ENV_VAR} to a folder of your own") from None
            if isinstance(e, PermissionError):
                raise ValueError(f"cache file {self.path} cannot be read ({e.strerror})") from None
            return False
        try:
            st = os.fstat(fd)
            _check_file(self.path, st)
            try:
                meta = json.loads(self.meta_path.read_text())
                size, digest = int(meta["size"]), str(meta["sha256"])
            except (OSError, ValueError, KeyError, TypeError):
                return False
            if st.st_size != size:
                return False
            ok = _sha256_fd(fd) == (size, digest)
        finally:
            os.close(fd)
        if ok:
            with contextlib.suppress(OSError):   # a read-only cache still serves
                os.utime(self.path)
        return ok

    def store_from(self, tmp: Path) -> None:
        """Move the finished file ``tmp`` (in the same folder) into place (mode 0600) and record it."""
        with open(tmp, "rb+") as fh:
            os.fchmod(fh.fileno(), _PRIVATE_FILE)
            os.fsync(fh.fileno())
        size, digest = _sha256_file(tmp)
        # drop the old record, move the file into place, then write its record: a reader sees
        # either no record (missing) or a record matching the file it describes
        with contextlib.suppress(OSError):
            self.meta_path.unlink()
        os.replace(tmp, self.path)
        atomic_write_bytes(self.meta_path, json.dumps({"size": size, "sha256": digest}).encode(), mode=_PRIVATE_FILE)
        if self.folder.name == "jit":
            evict_lru(self.folder, jit_max_bytes(), keep=(self.path.name,))

    def discard(self) -> None:
        """Remove the file and its record (a damaged artefact)."""
        for q in (self.meta_path, self.path):
            with contextlib.suppress(OSError):
                q.unlink()

    @contextlib.contextmanager
    def lock(self, shared: bool = False) -> Iterator[None]:
        """Hold an exclusive lock on this artefact (waits while another process builds it), or a
        shared one (``shared=True``: while loading it; :func:`evict_lru` skips it meanwhile).

        A wait longer than :data:`LOCK_NOTICE_S` is announced with the holder; a stale lock (its
        recorded holder is dead) is taken over; a wait longer than :func:`lock_timeout` raises
        :class:`CacheLockTimeout` naming the lock file and its holder."""
        fd = _acquire(self.lock_path, shared, self.path.name)
        try:
            yield
        finally:
            _release(fd, shared)

    def shared(self):
        """``lock(shared=True)``: hold while verifying and loading the artefact."""
        return self.lock(shared=True)

    def try_discard(self) -> bool:
        """Remove the artefact if no other process holds its lock (else leave it): True if removed."""
        import fcntl
        try:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, _PRIVATE_FILE)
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


# ---------------------------------------------------------------- locks with a holder and a bound

def _host() -> str:
    return socket.gethostname()


def _holder(fd: int) -> dict | None:
    """The holder recorded in a lock file (``{"pid", "host", "since"}``), or None (none recorded:
    free, held shared by loaders, or just being taken)."""
    try:
        raw = os.pread(fd, 4096, 0)
        h = json.loads(raw.decode()) if raw.strip() else None
        return h if isinstance(h, dict) and isinstance(h.get("pid"), int) else None
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def _holder_text(h: dict | None) -> str:
    if not h:
        return "another process (no holder recorded: it is loading the artefact)"
    since = h.get("since")
    when = (f", since {time.strftime('%H:%M:%S', time.localtime(since))}"
            if isinstance(since, (int, float)) else "")
    return f"pid {h['pid']} on host {h.get('host', '?')}{when}"


def _dead(h: dict | None) -> bool:
    """True if the recorded holder is a process of this host that no longer exists."""
    if not h or h.get("host") != _host():
        return False
    pid = h["pid"]
    if pid <= 0 or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:          # exists (e.g. another user's): alive
        return False
    return False


def _same_file(fd: int, path: Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _break_stale(path: Path, ino: tuple) -> bool:
    """Remove the lock file ``path`` if it is still the file ``ino`` (dev, inode) that was found
    stale; one breaker at a time per folder (``.break.lock``).  True if removed."""
    import fcntl
    gfd = os.open(path.parent / ".break.lock", os.O_RDWR | os.O_CREAT, _PRIVATE_FILE)
    try:
        fcntl.flock(gfd, fcntl.LOCK_EX)
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return False
        if (st.st_dev, st.st_ino) != ino:
            return False            # already replaced by another process
        path.unlink()
        return True
    finally:
        os.close(gfd)


def _acquire(path: Path, shared: bool, what: str) -> int:
    """Open and lock ``path`` (shared or exclusive), waiting with a notice, taking over a stale lock
    and giving up after :func:`lock_timeout`; returns the locked descriptor."""
    import fcntl
    timeout = lock_timeout()
    t0 = time.monotonic()
    delay, noticed = 0.02, False
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, _PRIVATE_FILE)
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            h = _holder(fd)
            st = os.fstat(fd)
            os.close(fd)
            if _dead(h):
                if _break_stale(path, (st.st_dev, st.st_ino)):
                    print(f"tailsitter-opt: took over the stale lock {path} (its holder, pid {h['pid']}, is gone; "
                          f"a process it started still held the lock)", file=sys.stderr, flush=True)
                continue
            waited = time.monotonic() - t0
            if waited >= timeout:
                raise CacheLockTimeout(
                    f"waited {waited:.0f} s for the cache lock {path}, held by {_holder_text(h)}: stop that "
                    f"process if it is stuck (or remove the lock file if it is gone); {LOCK_TIMEOUT_ENV} "
                    f"sets the wait (now {timeout:g} s)") from None
            if not noticed and waited >= min(LOCK_NOTICE_S, timeout / 2):
                noticed = True
                print(f"tailsitter-opt: waiting for the cache lock {path} ({what}), held by {_holder_text(h)}; "
                      f"giving up after {timeout:g} s ({LOCK_TIMEOUT_ENV})", file=sys.stderr, flush=True)
            time.sleep(min(delay, max(timeout - waited, 0.0) + 0.001))
            delay = min(delay * 1.5, 0.5)
            continue
        except BaseException:
            os.close(fd)
            raise
        if not _same_file(fd, path):   # a stale lock broken meanwhile: lock the new file instead
            os.close(fd)
            continue
        if not shared or _holder(fd) is not None:   # shared: any holder recorded is gone (it was exclusive)
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
        if not shared:
            with contextlib.suppress(OSError):
                os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": _host(), "since": time.time()}).encode(), 0)
        return fd


def _release(fd: int, shared: bool) -> None:
    import fcntl
    try:
        if not shared:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)      # no holder recorded while it is free
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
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
    return int(_positive_env(JIT_MAX_ENV, JIT_MAX_MB, "megabytes") * 1e6)


def evict_lru(folder: Path, max_bytes: int, pattern: str = "*.so", keep=()) -> list:
    """Remove the least recently used artefacts matching ``pattern`` (by their use stamp, the file's
    modification time) until those left add up to at most ``max_bytes``.

    Artefacts named in ``keep`` and those another process holds locked (being built or loaded) are
    not removed; one process evicts at a time (others wait their turn).  Returns the names removed.
    """
    folder = Path(folder)
    try:
        fd = _acquire(folder / ".evict.lock", False, "evicting")     # one evicting process at a time
    except OSError:
        return []
    removed = []
    try:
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
        _release(fd, False)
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


_TAG = "__t__"
_NUMERIC_KINDS = "biufc"


def encode_data(o, types=()):
    """``o`` as strict JSON-able data: None, bools, ints, floats, strings, lists, tuples, dicts,
    numpy arrays and scalars of numeric dtype, and instances of the classes ``types`` (their fields).
    Raises TypeError for anything else (a class not named, an object array, a function).

    >>> import numpy as np
    >>> decode_data(json.loads(json.dumps(encode_data((1.5, np.arange(3.0))))))
    (1.5, array([0., 1., 2.]))
    """

    import numpy as np
    if o is None or isinstance(o, (bool, str)) or type(o) in (int, float):
        return o
    if isinstance(o, np.ndarray) or isinstance(o, np.generic):
        a = np.asarray(o)
        if a.dtype.kind not in _NUMERIC_KINDS:
            raise TypeError(f"cache data: array of dtype {a.dtype} cannot be stored (numeric only)")
        return {_TAG: "nd" if isinstance(o, np.ndarray) else "np", "dtype": a.dtype.str, "shape": list(a.shape),
                "b64": base64.b64encode(np.ascontiguousarray(a).tobytes()).decode()}
    if isinstance(o, tuple) and type(o) is tuple:
        return {_TAG: "tuple", "v": [encode_data(v, types) for v in o]}
    if type(o) is list:
        return [encode_data(v, types) for v in o]
    if type(o) is dict:
        if all(type(k) is str for k in o) and _TAG not in o:
            return {k: encode_data(v, types) for k, v in o.items()}
        return {_TAG: "dict", "items": [[encode_data(k, types), encode_data(v, types)] for k, v in o.items()]}
    cls = type(o)
    if cls in tuple(types) and hasattr(o, "__dict__"):
        return {_TAG: "obj", "cls": f"{cls.__module__}:{cls.__qualname__}",
                "state": {k: encode_data(v, types) for k, v in vars(o).items()}}
    raise TypeError(f"cache data: {cls.__module__}.{cls.__qualname__} cannot be stored "
                    f"(not among the classes named: {[t.__qualname__ for t in types]})")


def decode_data(d, types=()):
    """The object :func:`encode_data` encoded (after a JSON round trip).  Objects are rebuilt only as
    instances of ``types``, by setting their fields: no constructor, method or import runs.
    Raises ValueError for anything else."""

    import numpy as np
    if d is None or isinstance(d, (bool, int, float, str)):
        return d
    if isinstance(d, list):
        return [decode_data(v, types) for v in d]
    if not isinstance(d, dict):
        raise ValueError(f"cache data: unexpected {type(d).__name__}")
    tag = d.get(_TAG)
    if tag is None:
        return {k: decode_data(v, types) for k, v in d.items()}
    if tag == "tuple":
        return tuple(decode_data(v, types) for v in d["v"])
    if tag == "dict":
        return {decode_data(k, types): decode_data(v, types) for k, v in d["items"]}
    if tag in ("nd", "np"):
        dt = np.dtype(str(d["dtype"]))
        if dt.kind not in _NUMERIC_KINDS:
            raise ValueError(f"cache data: dtype {dt} not allowed")
        shape = tuple(int(n) for n in d["shape"])
        a = np.frombuffer(base64.b64decode(d["b64"]), dtype=dt).reshape(shape).copy()
        return a if tag == "nd" else a[()]
    if tag == "obj":
        by_name = {f"{t.__module__}:{t.__qualname__}": t for t in types}
        cls = by_name.get(d["cls"])
        if cls is None:
            raise ValueError(f"cache data: class {d['cls']!r} is not among those expected")
        obj = object.__new__(cls)
        for k, v in d["state"].items():
            object.__setattr__(obj, str(k), decode_data(v, types))
        return obj
    raise ValueError(f"cache data: unknown tag {tag!r}")


def cached_data(name: str, key: str, build: Callable[[], object], types=()) -> tuple[object, bool]:
    """An object stored as data (:func:`encode_data`: JSON, arrays as raw bytes; never pickle) under
    ``name``/``key`` in the cache's ``objects/`` folder, or ``build()`` stored there first.

    ``types`` are the classes the object may contain (rebuilt from their fields when loaded).
    Returns ``(object, loaded)``; the same fallbacks as :func:`cached_functions` (no usable default
    folder: just ``build()``)."""
    folder = _usable_root("objects")
    if folder is None:
        return build(), False
    built = []

    def _write(tmp: Path) -> None:
        built.append(build())
        tmp.write_text(json.dumps({"format": 1, "data": encode_data(built[0], types)}))

    path = get_or_build(folder, f"{name}_{key}.data.json", _write)
    if built:
        prune(folder, f"{name}_*.data.json", keep=MAX_ENTRIES)
        for old in folder.glob(f"{name}_*.pkl"):       # the pickles of earlier versions: never read
            Artefact(folder, old.name).discard()
        return built[0], False
    try:
        stored = json.loads(path.read_text())
        if stored.get("format") != 1:
            raise ValueError("cache data: unknown format")
        return decode_data(stored["data"], types), True
    except (ValueError, KeyError, TypeError, AttributeError, OSError):  # verified but unreadable here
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
    folder = _usable_root("functions")
    if folder is None:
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
