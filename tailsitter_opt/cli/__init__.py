"""Command line: ``tailsitter-opt <command> ...`` (``tailsitter-opt --help``).

Each capability registers its own subcommand: the module named in ``COMMANDS`` provides
``register_cli(subparsers)``, which adds its parser and sets ``func`` (returning an exit code).
A bad argument gives a one-line error and exit code 2; a solver or data error exit code 1.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys

# subcommand module -> provides register_cli(subparsers)
COMMANDS = [
    "tailsitter_opt.cli.info",
    "tailsitter_opt.cli.trim",
    "tailsitter_opt.cli.linearize",
    "tailsitter_opt.cli.simulate",
    "tailsitter_opt.cli.transition",
    "tailsitter_opt.cli.diagnose",
]


class UsageError(Exception):
    """A bad command-line argument (exit code 2)."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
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


def parse_range(text: str, name: str = "range"):
    """``"a:b:step"`` (inclusive of b), ``"a,b,c"`` or ``"a"`` -> numpy array."""
    import numpy as np
    try:
        if ":" in text:
            parts = [float(t) for t in text.split(":")]
            if len(parts) != 3 or parts[2] == 0:
                raise ValueError
            a, b, s = parts
            n = int(np.floor((b - a) / s + 1e-9)) + 1
            if n < 1:
                raise ValueError
            return a + s * np.arange(n)
        return np.array([float(t) for t in text.split(",")])
    except ValueError:
        raise UsageError(f"--{name}: expected 'start:stop:step', 'a,b,c' or a number, got {text!r}") from None


def main(argv=None) -> int:
    """Run the command line; returns the exit code (0 ok, 1 solver or data failure, 2 bad input)."""
    import os
    os.environ.setdefault("MPLBACKEND", "Agg")  # figures are written to files: no window, whatever the display
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # output piped into e.g. `head`, which stopped reading
        import os
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except UsageError as e:
        print(f"tailsitter-opt {args.command}: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as e:
        print(f"tailsitter-opt {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    # import through the package, so that exception classes are the ones subcommands raise
    from tailsitter_opt.cli import main as _main
    sys.exit(_main())
