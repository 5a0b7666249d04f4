"""Shared fixtures. Paths are relative to this file so the suite runs from any directory."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER_TXT = ROOT.parent / "shared" / "paper.txt"


@pytest.fixture
def rng():
    """A seeded generator: every random test point is reproducible."""
    return np.random.default_rng(20261213)

import sys

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/reference.py, the independent transcription


def hand_rk4(formation, x0, dt, n):
    """Classical RK4 over ``formation.rhs``, stepped from Python: the reference for the one-call paths."""
    f = lambda x, t: np.array(formation.rhs(x, t)[0]).ravel()  # noqa: E731
    x, out = np.array(x0, float), [np.array(x0, float)]
    for k in range(n):
        t = k * dt
        k1 = f(x, t)
        k2 = f(x + dt / 2 * k1, t + dt / 2)
        k3 = f(x + dt / 2 * k2, t + dt / 2)
        k4 = f(x + dt * k3, t + dt)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.array(out)
