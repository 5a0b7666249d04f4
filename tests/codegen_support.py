"""Shared helpers of the code-generation tests: builds (memoised per spec), random inputs.

Builds go under pytest's temporary directories only. ``needs_cc`` skips a test with a clear
reason when the machine has no C compiler.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from symform.codegen import cgen, sil
from symform.codegen.errorbound import running_error_bound  # noqa: F401  (the tests import it from here)
from symform.codegen.discrete import (ControllerInput, ControllerSpec, ControllerState, DiscreteController,
                                      Message, Slot)

CC = cgen.compiler()
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler on this machine (set $CC or install gcc)")
needs_valgrind = pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")

#: binary32 unit roundoff
EPS32 = float(np.finfo(np.float32).eps) / 2


@dataclass
class Built:
    spec: ControllerSpec
    ctrl: DiscreteController
    folder: cgen.GeneratedFolder
    lib: Path
    c: cgen.CController


_CACHE: dict = {}
_RECORDINGS: dict = {}


def recording(spec: ControllerSpec) -> list:
    """:func:`symform.codegen.sil.default_recording` of ``spec``, memoised on what it depends on."""
    key = (spec.max_in_degree, spec.law.name, spec.period, spec.discretisation, spec.neighbour_delay, spec.dt_max)
    if key not in _RECORDINGS:
        _RECORDINGS[key] = sil.default_recording(spec)
    return _RECORDINGS[key]


def build(tmp_path_factory, spec: ControllerSpec) -> Built:
    """Generate, compile (strict flags) and load ``spec``; memoised for the session."""
    if spec not in _CACHE:
        root = tmp_path_factory.mktemp(f"cg_{spec.precision}")
        ctrl = DiscreteController(spec)
        folder = cgen.generate(spec, root / "src", controller=ctrl, recording=recording(spec))
        lib = cgen.compile_library(folder, root / "build")
        _CACHE[spec] = Built(spec, ctrl, folder, lib, cgen.CController(lib, spec, ctrl.nx))
    return _CACHE[spec]


def random_case(rng, ctrl: DiscreteController, scale: float = 1.0):
    """A random state and input in the ranges a flight meets, scaled by ``scale`` (<= 1 zooms
    in on the sign terms' neighbourhood of 0). Every slot and the leader are healthy."""
    spec = ctrl.spec
    x = np.zeros(ctrl.nx)
    mag = {"xi_theta": 0.05, "xi_omega": 0.5, "z_omega": 0.5, "d_hat": 2.0, "eta": 5.0,
           "sigma0": 0.01, "sigma1": 0.05, "sigma2": 0.05}
    for f in ctrl.state:
        x[ctrl.state.slice(f.name)] = scale * mag.get(f.name, 0.1) * rng.normal(size=3)
    state = ControllerState(x, int(rng.integers(0, 10**6)), bool(rng.random() < 0.8))
    slots = []
    for _ in range(spec.max_in_degree):
        valid = bool(rng.random() < 0.8)
        msg = Message(scale * 0.3 * rng.normal(size=3), scale * rng.normal(size=3),
                      scale * 3 * rng.normal(size=3), int(rng.integers(0, 100)))
        slots.append(Slot(msg, float(rng.uniform(0.2, 2.0)), valid))
    pinned = rng.random() < 0.5 or not any(s.valid for s in slots)
    inp = ControllerInput(
        theta=scale * 0.3 * rng.normal(size=3), omega=scale * rng.normal(size=3),
        dt=float(spec.period * rng.uniform(0.5, 2.0)), slots=tuple(slots),
        theta0=scale * 0.2 * rng.normal(size=3), dtheta0=scale * 0.1 * rng.normal(size=3),
        ddtheta0=scale * 0.05 * rng.normal(size=3), leader_weight=float(rng.uniform(0.2, 2.0)) if pinned else 0.0)
    return state, inp


def outputs_vector(out) -> np.ndarray:
    """torque, torque_cmd, message, next state as one vector (for comparisons)."""
    return np.concatenate([out.torque, out.torque_cmd, out.message.vector, out.state.x])

