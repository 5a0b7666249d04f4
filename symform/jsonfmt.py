"""JSON written at a fixed precision, so regenerating a file changes only what changed.

``verification.json`` holds residuals of order 1e-16 and random-point statistics whose last
digits move with the platform's rounding; written with every digit, each regeneration was a
diff of digit churn. :func:`dumps` writes every float with :data:`DIGITS` significant digits
(integers, strings, booleans and None unchanged), through this one formatter.
"""
from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["DIGITS", "rounded", "dumps"]

#: Significant digits of every float written by :func:`dumps`.
DIGITS = 6


def rounded(obj, digits: int = DIGITS):
    """``obj`` with every float (NumPy ones too) rounded to ``digits`` significant digits, recursively."""
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        return float(f"{x:.{digits}g}") if math.isfinite(x) else x
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, dict):
        return {k: rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return rounded(obj.tolist(), digits)
    return obj


def dumps(obj, *, digits: int = DIGITS, default=None, **kwargs) -> str:
    """``json.dumps`` of :func:`rounded` ``obj`` (``default`` converts other objects first)."""
    if default is not None:
        obj = json.loads(json.dumps(obj, default=default))
    return json.dumps(rounded(obj, digits), **kwargs)
