"""Compile a ``casadi.Function`` to C with gcc into the disk cache and load it back.

The cache folder is ``$TAILSITTER_OPT_CACHE`` or ``~/.cache/tailsitter_opt/jit``.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["compile_function", "cache_dir"]


def cache_dir() -> Path:
    d = os.environ.get("TAILSITTER_OPT_CACHE")
    p = Path(d) if d else Path.home() / ".cache" / "tailsitter_opt" / "jit"
    p.mkdir(parents=True, exist_ok=True)
    return p


def compile_function(fun: ca.Function, flags=("-O2",), verbose=False) -> ca.Function:
    """``fun`` compiled to C with gcc and loaded back (``casadi.external``), cached on disk by the
    hash of its generated source.  Raises RuntimeError if gcc is missing or fails."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler (gcc/cc) found for jit; use jit=False")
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
        code = src.read_bytes()
    key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode()).hexdigest()[:20]
    so = cache_dir() / f"{fun.name()}_{key}.so"
    if not so.exists():
        with tempfile.TemporaryDirectory() as td:
            c = Path(td) / "f.c"
            c.write_bytes(code)
            tmp = Path(td) / "f.so"
            r = subprocess.run([cc, "-shared", "-fPIC", *flags, "-o", str(tmp), str(c)], capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(f"jit: {cc} failed (exit {r.returncode}): {r.stderr[-2000:]}")
            shutil.move(str(tmp), str(so))
    return ca.external(fun.name(), str(so))
