"""Compiled CasADi functions of the analysis, kept in the disk cache, and a fast evaluator.

:func:`compiled_library` generates C for a set of ``casadi.Function`` s (and optionally the
derivative functions of an ``nlpsol``), compiles them with gcc into one shared library and keeps
it in the package's disk cache (:mod:`tailsitter_opt._cache`: atomic, size and SHA-256 verified,
built under a lock).  The library is named by a key of the caller's choosing (built from the
serialized model functions, so that another vehicle, other effects or another version of the
generating code never reuse it), so a later process loads it without building anything.

:class:`Evaluator` calls a function through CasADi's buffer interface, reading and writing
numpy arrays in place: a call costs about a microsecond instead of the ~40 us of a Python-level
``Function.__call__`` with its conversions, which is most of the cost of a compiled Newton step.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from tailsitter_opt._cache import Artefact, cache_root, compile_policy_from_env, function_key, get_or_build

__all__ = ["compiled_library", "cached_library", "library_for", "library_key", "Evaluator",
           "compile_policy", "set_compile_policy", "POLICY_ENV"]

#: environment variable choosing when the analysis compiles: "auto" (default), "always", "never"
POLICY_ENV = "TAILSITTER_OPT_COMPILE"
_POLICIES = ("auto", "always", "never")
_policy: str | None = None


def compile_policy() -> str:
    """When the analysis functions are compiled to C.

    ``"auto"`` (default): a library already in the disk cache is used, none is built (the
    functions run in CasADi's interpreter); ``"always"``: a missing library is built (once per
    model, 5-20 s, announced on stderr; the command line does this); ``"never"``: interpret.
    Set with :func:`set_compile_policy` or the environment variable ``TAILSITTER_OPT_COMPILE``.
    """
    if _policy is not None:
        return _policy
    return compile_policy_from_env()


def set_compile_policy(policy: str | None) -> None:
    """Set :func:`compile_policy` for this process (None: back to the environment's)."""
    global _policy
    if policy is not None and policy not in _POLICIES:
        raise ValueError(f"compile policy must be one of {_POLICIES} or None, got {policy!r}")
    _policy = policy


def cached_library(name: str, key: str) -> Path | None:
    """The verified library ``name_key.so`` if it is in the disk cache, else None (no build)."""
    art = Artefact(cache_root("jit"), f"{name}_{key}.so")
    return art.path if art.verified() else None


def library_for(name: str, key_parts: Callable[[], tuple], build: Callable[[], tuple], what: str,
                policy: str | None = None) -> Path | None:
    """The library to use under ``policy`` (default :func:`compile_policy`), or None: interpret.

    ``key_parts()`` gives the parts of its key (called unless the policy is "never").  Under
    "always" a failing compiler falls back to the interpreter with one line on stderr.
    """
    policy = compile_policy() if policy is None else policy
    if policy == "never":
        return None
    key = library_key(*key_parts())
    if policy == "auto":
        return cached_library(name, key)
    try:
        return compiled_library(name, key, build, what=what)
    except (RuntimeError, OSError) as e:
        print(f"tailsitter-opt: {what} not compiled ({str(e)[:200]}); using the interpreter", file=sys.stderr)
        return None


def library_key(*parts) -> str:
    """A short key of a library: the package and CasADi versions and ``parts``."""
    return function_key(*parts)


def compiled_library(name: str, key: str, build: Callable[[], tuple], what: str = "solver") -> Path | None:
    """The shared library ``name_key.so`` from the disk cache, compiled first if missing.

    Parameters
    ----------
    name : str
        File-name stem of the library.
    key : str
        Identifies its content (see :func:`library_key`).
    build : callable
        ``build() -> (functions, nlpsol or None)``: called only when the library must be built.
    what : str
        What is compiled, for the one line printed on stderr while compiling.

    Returns
    -------
    Path or None
        The library, or None if no C compiler is available.

    Raises
    ------
    RuntimeError
        If the compiler fails.
    ValueError
        If the cache folder is unusable (the message names ``TAILSITTER_OPT_CACHE``).
    """
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return None

    def _build(tmp: Path) -> None:
        fns, solver = build()
        print(f"tailsitter-opt: compiling the {what} for this model (once per model; 5-20 s) ...",
              file=sys.stderr, flush=True)
        with tempfile.TemporaryDirectory() as td:
            cwd = os.getcwd()
            sources = ["fns.c"]
            try:
                os.chdir(td)
                cg = ca.CodeGenerator("fns.c", {"with_header": False})
                for f in fns:
                    cg.add(f)
                cg.generate()
                if solver is not None:
                    solver.generate_dependencies("nlp.c")
                    sources.append("nlp.c")
            finally:
                os.chdir(cwd)
            r = subprocess.run([cc, "-shared", "-fPIC", "-O1", "-o", str(tmp), *[str(Path(td) / s) for s in sources]],
                               capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"{what}: {cc} failed (exit {r.returncode}): {r.stderr[-2000:]}")

    return get_or_build(cache_root("jit"), f"{name}_{key}.so", _build)


class Evaluator:
    """Call a ``casadi.Function`` with dense inputs and one dense output, in place.

    Parameters
    ----------
    fun : casadi.Function
        Its inputs and its single output must be dense.

    Notes
    -----
    ``ev(*arrays)`` copies the arrays into the input buffers, evaluates, and returns a copy of
    the output (column-major order, flattened).
    """

    def __init__(self, fun: ca.Function):
        if fun.n_out() != 1:
            raise ValueError(f"Evaluator: {fun.name()} must have one output, has {fun.n_out()}")
        for i in range(fun.n_in()):
            if not fun.sparsity_in(i).is_dense():
                raise ValueError(f"Evaluator: input {i} of {fun.name()} is not dense")
        if not fun.sparsity_out(0).is_dense():
            raise ValueError(f"Evaluator: the output of {fun.name()} is not dense")
        self.fun = fun
        self._in = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self._out = np.zeros(fun.nnz_out(0))
        self._buf, self._eval = fun.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self._out))

    def __call__(self, *args) -> np.ndarray:
        for a, v in zip(self._in, args):
            a[:] = np.ravel(v, order="F")
        self._eval()
        return self._out.copy()
