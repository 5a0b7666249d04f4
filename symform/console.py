"""Lines on the terminal: one write per line under a lock, so parallel runs never interleave."""
from __future__ import annotations

import sys
import threading

__all__ = ["say", "warn"]

_LOCK = threading.Lock()


def say(msg: str, file=None) -> None:
    """Print ``msg`` as whole line(s) (one ``write`` under a lock, then flushed): safe from any thread."""
    out = sys.stdout if file is None else file
    with _LOCK:
        out.write(f"{msg}\n")
        out.flush()


def warn(msg: str) -> None:
    """:func:`say` on standard error."""
    say(msg, file=sys.stderr)
