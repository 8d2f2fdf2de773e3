"""Compile a ``casadi.Function`` to C with gcc into the disk cache and load it back.

The compiled libraries live in ``jit/`` of the package's disk cache (``$TAILSITTER_OPT_CACHE`` or
``~/.cache/tailsitter_opt``, see :mod:`tailsitter_opt._cache`): written atomically, their size and
SHA-256 recorded beside them and checked before every load, rebuilt when damaged, built under a
file lock so concurrent runs compile once.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from tailsitter_opt._cache import cache_root, get_or_build

__all__ = ["compile_function", "cache_dir"]


def cache_dir() -> Path:
    """The folder of the compiled libraries (created if missing).

    Raises ValueError naming ``TAILSITTER_OPT_CACHE`` if it cannot be used."""
    return cache_root("jit")


def _generate_c(fun: ca.Function) -> bytes:
    with tempfile.TemporaryDirectory() as td:
        src = Path(td) / f"{fun.name()}.c"
        cg = ca.CodeGenerator(src.name, {"with_header": False})
        cg.add(fun)
        cwd = os.getcwd()
        try:
            os.chdir(td)
            cg.generate()
        finally:
            os.chdir(cwd)
        return src.read_bytes()


def compile_function(fun: ca.Function, flags=("-O2",), verbose=False) -> ca.Function:
    """``fun`` compiled to C with gcc and loaded back (``casadi.external``).

    Parameters
    ----------
    fun : casadi.Function
        The function to compile.
    flags : sequence of str
        Compiler flags.
    verbose : bool
        Print a line when a library is compiled (not found in the cache).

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
    code = _generate_c(fun)
    key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode()).hexdigest()[:20]

    def build(tmp: Path) -> None:
        if verbose:
            print(f"jit: compiling {fun.name()} with {cc} ...", flush=True)
        with tempfile.TemporaryDirectory() as td:
            c = Path(td) / "f.c"
            c.write_bytes(code)
            r = subprocess.run([cc, "-shared", "-fPIC", *flags, "-o", str(tmp), str(c)],
                               capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"jit: {cc} failed (exit {r.returncode}): {r.stderr[-2000:]}")

    so = get_or_build(cache_dir(), f"{fun.name()}_{key}.so", build)
    return ca.external(fun.name(), str(so))
