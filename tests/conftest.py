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
