"""How every report prints a number (one place, so the paper and fault reports agree)."""
from __future__ import annotations

import math

__all__ = ["fmt"]


def fmt(x, digits: int = 3) -> str:
    """Compact number: ``1.87e-05``, ``0.015``, ``0``, ``—`` for None."""
    if x is None:
        return "—"
    x = float(x)
    if x == 0:
        return "0"
    if not math.isfinite(x):
        return str(x)
    if 1e-3 <= abs(x) < 1e4:
        return f"{x:.{digits}g}"
    return f"{x:.{digits - 1}e}"
