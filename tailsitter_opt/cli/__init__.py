"""Command line: ``tailsitter-opt <command> ...`` (``tailsitter-opt --help``).

Each capability registers its own subcommand: the module named in ``COMMANDS`` provides
``register_cli(subparsers)``, which adds its parser and sets ``func`` (returning an exit code).

Errors are one line on stderr, never a traceback (``TAILSITTER_OPT_TRACEBACK=1`` shows it):
exit code 2 for bad input (argparse errors, :class:`UsageError`, and the ``ValueError``,
``TypeError`` and ``OSError`` a capability raises), 1 for a solver that failed, 130 when
interrupted (Ctrl-C stops any command within about a second, IPOPT included, and leaves no
output file: :mod:`tailsitter_opt._interrupt`).  A closed standard output is refused up front.
Output files are planned and written through :mod:`tailsitter_opt.cli._common`.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import os
import sys
import threading

from tailsitter_opt.cli._common import UsageError, discard_all

# subcommand module -> provides register_cli(subparsers)
COMMANDS = [
    "tailsitter_opt.cli.info",
    "tailsitter_opt.cli.trim",
    "tailsitter_opt.cli.linearize",
    "tailsitter_opt.cli.simulate",
    "tailsitter_opt.cli.transition",
    "tailsitter_opt.cli.diagnose",
    "tailsitter_opt.cli.airframe",
    "tailsitter_opt.cli.propeller",
    "tailsitter_opt.cli.import_ulog",
    "tailsitter_opt.cli.import_log",
    "tailsitter_opt.cli.montecarlo",
    "tailsitter_opt.cli.sweep",
]


def one_line(text) -> str:
    """``text`` on one line (whitespace runs collapsed), at most 400 characters."""
    s = " ".join(str(text).split())
    return s if len(s) <= 400 else s[:397] + "..."


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (``prog: error: message``), exit code 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="tailsitter-opt",
        description="Quadrotor tail-sitter flight dynamics on one symbolic CasADi model: "
                    "trim curves, linear stability, transition optimisation, closed-loop "
                    "simulation, sim-to-real diagnosis.")
    from tailsitter_opt import __version__
    ap.add_argument("--version", action="version", version=f"tailsitter-opt {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for modname in COMMANDS:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name == modname:
                continue  # capability not installed in this build
            raise
        reg = getattr(mod, "register_cli", None)
        if reg is not None:
            reg(sub)
    return ap


def emit_json(obj) -> None:
    """Print one JSON object on stdout (numpy scalars and arrays converted)."""
    import numpy as np

    def conv(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    print(json.dumps(obj, default=conv, allow_nan=False))


def parse_range(text: str, name: str = "range", max_points: float | None = None):
    """``"a:b:step"`` (inclusive of b), ``"a,b,c"`` or ``"a"`` -> numpy array of finite values.

    With ``max_points``, a range of more points is refused (before it is built) with a
    :class:`UsageError` that names ``--allow-large``."""
    import numpy as np
    bad = UsageError(f"--{name}: expected 'start:stop:step', 'a,b,c' or a number, got {text!r}")
    try:
        if ":" in text:
            parts = [float(t) for t in text.split(":")]
            if len(parts) != 3 or parts[2] == 0 or not all(map(math.isfinite, parts)):
                raise bad
            a, b, s = parts
            n_float = math.floor((b - a) / s + 1e-9) + 1
            if n_float < 1:
                raise bad
            if max_points is not None and n_float > max_points:
                raise UsageError(f"--{name}: {text!r} has {n_float:.3g} points, more than the limit of "
                                 f"{max_points:.3g}; pass --allow-large to run it anyway")
            return a + s * np.arange(int(n_float))
        vals = np.array([float(t) for t in text.split(",")])
    except (ValueError, OverflowError):
        raise bad from None
    if not np.all(np.isfinite(vals)):
        raise bad
    if max_points is not None and vals.size > max_points:
        raise UsageError(f"--{name}: {vals.size} points, more than the limit of {max_points:.3g}; "
                         f"pass --allow-large to run it anyway")
    return vals


def _quiet_environment() -> None:
    """Environment for a command-line run: figures go to files, no pygame banner, no audio."""
    os.environ.setdefault("MPLBACKEND", "Agg")  # no window, whatever the display
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")  # the joystick needs no sound device
    # the commands' matrices are small: a multi-threaded BLAS only spins (10x slower least squares
    # on a busy 2-core machine); set the variables to override
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def _stdout_open() -> bool:
    """False when the program was started with its standard output closed (``>&-``)."""
    if sys.stdout is None:
        return False
    try:
        fd = sys.stdout.fileno()
    except (OSError, ValueError, AttributeError):
        return True                 # not a file (a test's capture): printing works
    try:
        os.fstat(fd)
    except OSError:
        return False
    return True


def _stdout_to_devnull() -> None:
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _solver_errors() -> tuple:
    """The capabilities' solver-failure exceptions that are already imported (exit code 1)."""
    found = []
    for mod, name in (("tailsitter_opt.sim.simulator", "SimulationError"),
                      ("tailsitter_opt.transition.optimize", "TransitionError")):
        m = sys.modules.get(mod)
        if m is not None and isinstance(getattr(m, name, None), type):
            found.append(getattr(m, name))
    return tuple(found)


def _run(args) -> int:
    """Run the subcommand and flush stdout (so a full disk is reported here, not at exit)."""
    code = int(args.func(args) or 0)
    sys.stdout.flush()
    return code


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 solver failure, 2 bad input, 130 interrupted)."""
    _quiet_environment()
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 0
    name = f"tailsitter-opt {args.command}"
    if not _stdout_open():
        if sys.stderr is not None:
            print(f"{name}: error: standard output is closed: every command prints its result there; "
                  f"redirect it (e.g. > /dev/null) instead of closing it", file=sys.stderr)
        return 2
    from tailsitter_opt import _interrupt
    restore = _interrupt.install()
    try:
        code = _main(args, name)
    finally:
        restore()
    if code == 130 and argv is None and _busy_threads():
        # the program itself (not a call from Python): a task thread still finishing its step
        # must not hold the exit; the outputs' temporaries are already removed
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(130)
    return code


def _interrupted(name) -> int:
    """Ctrl-C: no more repeated SIGINTs, every output's temporaries removed, one line, 130."""
    from tailsitter_opt import _interrupt
    while True:
        try:
            _interrupt.acknowledge()
            discard_all()
            _close_progress_bars()
            print(f"{name}: interrupted", file=sys.stderr)
            return 130
        except KeyboardInterrupt:  # a SIGINT repeated before it was acknowledged
            continue


def _busy_threads() -> bool:
    """True if a thread the exit would wait for (not a daemon) is still alive."""
    return any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread())


def _close_progress_bars() -> None:
    """Close the progress bars an interrupt left open (else they redraw after the last line)."""
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ()) or ()):
        with contextlib.suppress(Exception):
            bar.close()


def _main(args, name) -> int:
    from tailsitter_opt import _interrupt
    try:
        from tailsitter_opt._cache import check_environment
        check_environment()     # a bad cache or compiler variable is refused before any work
        code = _run(args)
        _interrupt.check()      # a solver swallowed Ctrl-C and the command returned anyway
        return code
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading
        _stdout_to_devnull()
        return 0
    except KeyboardInterrupt:
        return _interrupted(name)
    except Exception as e:
        if _interrupt.requested():  # a solver turned Ctrl-C into a failure (e.g. IPOPT's status)
            return _interrupted(name)
        if os.environ.get("TAILSITTER_OPT_TRACEBACK"):
            raise
        if isinstance(e, OSError) and getattr(e, "filename", None) is None and e.errno is not None:
            _stdout_to_devnull()  # stdout itself failed (e.g. a full disk): do not fail again at exit
        solver = _solver_errors()
        if solver and isinstance(e, solver):
            print(f"{name}: error: {one_line(e)}", file=sys.stderr)
            return 1
        if isinstance(e, (UsageError, ValueError, TypeError, OSError)):
            msg = e.strerror if isinstance(e, OSError) and e.strerror and not str(e) else e
            if isinstance(e, OSError) and e.strerror and e.filename:
                msg = f"{e.filename}: {e.strerror}"
            print(f"{name}: error: {one_line(msg)}", file=sys.stderr)
            return 2
        print(f"{name}: error: {type(e).__name__}: {one_line(e)} (an internal error; rerun with "
              f"TAILSITTER_OPT_TRACEBACK=1 to see where)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    # import through the package, so that exception classes are the ones subcommands raise
    from tailsitter_opt.cli import main as _main
    sys.exit(_main())
