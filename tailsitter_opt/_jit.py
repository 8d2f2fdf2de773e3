"""Compile a ``casadi.Function`` to C with gcc into the disk cache and load it back.

The compiled libraries live in ``jit/`` of the package's disk cache (``$TAILSITTER_OPT_CACHE`` or
``~/.cache/tailsitter_opt``, see :mod:`tailsitter_opt._cache`): written atomically, their size and
SHA-256 recorded beside them and checked before every load, rebuilt when damaged, built under a
file lock so concurrent runs compile once, loaded under a shared lock (so that the folder's size
cap, :func:`tailsitter_opt._cache.evict_lru`, never removes a library while it is being loaded).
A library is loaded only from a folder owned by the current user and writable by no one else, and
only if the file itself is the user's and writable by no one else (see "What the cache trusts" in
:mod:`tailsitter_opt._cache`).

The flags are part of a library's key.  The simulator's rollouts are compiled with
:data:`ROLLOUT_FLAGS` (``-O3``: 2 % less CPU than ``-O2`` on the closed-loop rollout, measured
by CPU time (249 against 244 simulated s per CPU s for 8 runs), with bit-identical results; no
``-march=native``, so a cache can be shared by machines of one architecture and no fused
multiply-add changes the last bits).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi as ca

from tailsitter_opt._cache import Artefact, CacheTrustError, cache_root, get_or_build

__all__ = ["compile_function", "cache_dir", "is_compiled", "DEFAULT_FLAGS", "ROLLOUT_FLAGS"]

#: default compiler flags
DEFAULT_FLAGS = ("-O2",)
#: flags of the simulator's rollouts (see the module docstring)
ROLLOUT_FLAGS = ("-O3",)


def cache_dir() -> Path:
    """The folder of the compiled libraries (created if missing).

    Raises ValueError naming ``TAILSITTER_OPT_CACHE`` if it cannot be used."""
    return cache_root("jit")


def _generate_c(fun: ca.Function) -> bytes:
    with tempfile.TemporaryDirectory() as td:
        src = Path(td) / f"{fun.name()}.c"
        cg = ca.CodeGenerator(src.name, {"with_header": False})
        cg.add(fun)
        # into the folder by prefix, not by changing the working directory: that is the process's,
        # and two threads compiling at once (a campaign's two in-process threads) raced on it
        cg.generate(str(td) + os.sep)
        return src.read_bytes()


def _artefact_name(name: str, key: str) -> str:
    return f"{name}_{key}.so"


def _keyed(key: str, flags) -> str:
    return hashlib.sha256(f"{key} {' '.join(flags)} {ca.__version__}".encode()).hexdigest()[:24]


def is_compiled(name: str, key: str, flags=DEFAULT_FLAGS) -> bool:
    """True if the library of ``compile_function(..., key=key, name=name)`` is in the cache and
    intact (size and SHA-256 checked); builds nothing."""
    try:
        return Artefact(cache_dir(), _artefact_name(name, _keyed(key, flags))).verified()
    except CacheTrustError:
        raise
    except ValueError:
        return False


def compile_function(fun, flags=DEFAULT_FLAGS, verbose=False, key: str | None = None,
                     name: str | None = None) -> ca.Function:
    """``fun`` compiled to C with gcc and loaded back (``casadi.external``).

    Parameters
    ----------
    fun : casadi.Function or callable
        The function to compile, or (with ``key``) a callable returning it, called only when the
        library is not in the cache.
    flags : sequence of str
        Compiler flags.
    verbose : bool
        Print a line when a library is compiled (not found in the cache).
    key : str, optional
        Cache key of the function's content (e.g. from :func:`tailsitter_opt._cache.function_key`);
        default: the hash of its generated C source (which needs the function built).
    name : str, optional
        The function's name (required with a callable ``fun``).

    Returns
    -------
    casadi.Function
        The compiled function, same inputs and outputs as ``fun``.  Cached on disk by the hash of
        its generated source, the flags and the CasADi version.

    Raises
    ------
    RuntimeError
        If gcc is missing or fails.
    ValueError
        If the cache folder is unusable (names ``TAILSITTER_OPT_CACHE``).
    """
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler (gcc/cc) found for jit; use jit=False")
    folder = cache_dir()     # the environment and the folder checked before any work
    if key is None:
        if callable(fun) and not isinstance(fun, ca.Function):
            fun = fun()
        code = _generate_c(fun)
        key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode()).hexdigest()[:20]
        name = fun.name()
    else:
        key = _keyed(key, flags)
        name = name or fun.name()
        code = None

    def build(tmp: Path) -> None:
        nonlocal fun, code
        if code is None:
            if callable(fun) and not isinstance(fun, ca.Function):
                fun = fun()
            if fun.name() != name:  # e.g. a mapaccum names itself after its factors: wrap under our name
                xs = fun.mx_in()
                fun = ca.Function(name, xs, fun.call(xs), fun.name_in(), fun.name_out())
            code = _generate_c(fun)
        if verbose:
            print(f"jit: compiling {name} with {cc} (once: the library is kept in the disk cache) ...",
                  file=sys.stderr, flush=True)
        with tempfile.TemporaryDirectory() as td:
            c = Path(td) / "f.c"
            c.write_bytes(code)
            r = subprocess.run([cc, "-shared", "-fPIC", *flags, "-o", str(tmp), str(c)],
                               capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"jit: {cc} failed (exit {r.returncode}): {r.stderr[-2000:]}")

    art_name = _artefact_name(name, key)
    for _ in range(3):
        with Artefact(folder, art_name).shared():   # not evicted while being loaded
            if Artefact(folder, art_name).verified():
                return ca.external(name, str(folder / art_name))
        get_or_build(folder, art_name, build)       # builds under the exclusive lock (not while holding ours)
    raise RuntimeError(f"jit: {art_name} was removed from {folder} three times while loading it")
