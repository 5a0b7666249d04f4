"""Ctrl-C that waits for a save: a finished run is never lost to an interruption.

:func:`deferred_interrupt` holds SIGINT while its body runs (saving a run that has finished
computing, and recording that it is saved) and raises :class:`KeyboardInterrupt` right
after the body when Ctrl-C was pressed during it. Everything else stays interruptible at
once: only the short stretch between "computed" and "saved" is protected.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["deferred_interrupt", "pending"]

_state = threading.local()


def pending() -> bool:
    """True when Ctrl-C arrived during the :func:`deferred_interrupt` body now running (main thread)."""
    return bool(getattr(_state, "received", False))


@contextmanager
def deferred_interrupt():
    """Hold SIGINT until the body has finished, then raise :class:`KeyboardInterrupt` if one came.

    Only the main thread receives signals in Python, so elsewhere (and when SIGINT is ignored
    or left to the operating system's default) this does nothing. Nested uses share the
    outermost one. When the body itself raises, its exception propagates (the interruption
    is then moot: the caller is already unwinding).
    """
    if threading.current_thread() is not threading.main_thread() or getattr(_state, "active", False):
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if not callable(previous):                 # SIG_IGN, SIG_DFL, or installed outside Python
        yield
        return

    def hold(signum, frame):
        _state.received = True
        _state.frame = frame

    _state.active, _state.received, _state.frame = True, False, None
    signal.signal(signal.SIGINT, hold)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        received, frame = _state.received, _state.frame
        _state.active, _state.received, _state.frame = False, False, None
    if received:
        previous(signal.SIGINT, frame)         # delivered now: Python's default handler raises KeyboardInterrupt
