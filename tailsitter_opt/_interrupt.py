"""Ctrl-C (SIGINT) that stops a run, even inside a solver that catches it.

IPOPT through CasADi checks for SIGINT between iterations and, when Python's handler raises
``KeyboardInterrupt`` there, CasADi swallows it: the solve ends with the status
``NonIpopt_Exception_Thrown`` (or ``User_Requested_Stop``) and the caller, seeing a failed solve,
goes on (the next trim point, another start of a transition, the next sweep point).
:func:`install` (the command line's) sets a SIGINT handler that

* records the request (:func:`requested`, :func:`check`), so that code which can tell (a task
  loop, the command line after a command returned) stops with ``KeyboardInterrupt``;
* raises ``KeyboardInterrupt`` where Python can (the default behaviour);
* and, until the command line has taken the interrupt (:func:`acknowledge`), sends SIGINT again
  every :data:`REPEAT_S` seconds, so that every later solve is cut short too and the
  ``KeyboardInterrupt`` reaches Python code between two solves.

Cleanup that must not be cut short (removing temporary files, closing a Dask cluster) runs inside
:func:`shielded`: the handler records the signal there but does not raise.
"""
from __future__ import annotations

import contextlib
import os
import signal
import threading

__all__ = ["install", "requested", "check", "acknowledge", "shielded", "reset", "REPEAT_S"]

#: seconds between the repeated SIGINTs while the interrupt has not reached the command line
REPEAT_S = 0.2

_lock = threading.Lock()
_state = {"requested": False, "acknowledged": False, "shield": 0, "repeater": None}


def requested() -> bool:
    """True once SIGINT arrived (since :func:`install` or :func:`reset`)."""
    return _state["requested"]


def check() -> None:
    """Raise ``KeyboardInterrupt`` if SIGINT arrived (for loops between solver calls and tasks)."""
    if _state["requested"] and not _state["acknowledged"]:
        raise KeyboardInterrupt


def acknowledge() -> None:
    """The interrupt reached its handler: stop repeating it and raise it no more."""
    _state["acknowledged"] = True


def reset() -> None:
    """Forget an interrupt (a new run starts)."""
    _state.update(requested=False, acknowledged=False)


@contextlib.contextmanager
def shielded():
    """A block that SIGINT does not cut short (it is recorded and raised after the block if it
    came inside it)."""
    with _lock:
        _state["shield"] += 1
    try:
        yield
    finally:
        with _lock:
            _state["shield"] -= 1


def _repeat(pid: int) -> None:
    ev = threading.Event()
    while not ev.wait(REPEAT_S):
        if _state["acknowledged"] or not _state["requested"]:
            return
        if _state["shield"] == 0:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGINT)


def _handler(signum, frame):
    _state["requested"] = True
    if _state["acknowledged"]:
        return
    rep = _state["repeater"]
    if rep is None or not rep.is_alive():
        rep = threading.Thread(target=_repeat, args=(os.getpid(),), name="sigint-repeat", daemon=True)
        _state["repeater"] = rep
        rep.start()
    if not _state["shield"]:
        raise KeyboardInterrupt


def install():
    """Install the handler (main thread only; elsewhere a no-op).  Returns a function restoring
    the previous handler."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    reset()
    previous = signal.getsignal(signal.SIGINT)
    signal.signal(signal.SIGINT, _handler)

    def restore():
        acknowledge()
        with contextlib.suppress(ValueError, TypeError):
            signal.signal(signal.SIGINT, previous)
        rep = _state["repeater"]
        if rep is not None:
            rep.join(2 * REPEAT_S)
        reset()
    return restore
