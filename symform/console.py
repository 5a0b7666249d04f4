"""Lines on the terminal: one write per line under a lock, so parallel runs never interleave."""
from __future__ import annotations

import re
import sys
import threading
import warnings
from contextlib import contextmanager

__all__ = ["say", "warn", "warnings_as_lines"]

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


@contextmanager
def warnings_as_lines(prefix: str):
    """symform's warnings as one line each (``{prefix}: warning: ...``), once, without a source line.

    Other libraries' warnings keep Python's format. The scenario and the simulation check the
    same step size: their two StabilityWarnings about one ``dt`` print once.
    """
    from .errors import StabilityWarning

    seen: set = set()
    with warnings.catch_warnings():
        default = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if not category.__module__.startswith("symform"):
                return default(message, category, filename, lineno, file, line)
            text = str(message)
            key = (category, re.sub(r"^.*?\bdt = ", "dt = ", text) if issubclass(category, StabilityWarning) else text)
            if key not in seen:
                seen.add(key)
                warn(f"{prefix}: warning: {text}")

        warnings.showwarning = show
        yield
