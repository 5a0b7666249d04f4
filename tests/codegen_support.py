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

from symform.codegen import cgen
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


def build(tmp_path_factory, spec: ControllerSpec) -> Built:
    """Generate, compile (strict flags) and load ``spec``; memoised for the session."""
    if spec not in _CACHE:
        root = tmp_path_factory.mktemp(f"cg_{spec.precision}")
        ctrl = DiscreteController(spec)
        folder = cgen.generate(spec, root / "src", controller=ctrl)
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


# ---------------------------------------------------------------------- running error bound
def running_error_bound(fn, args: list, unit: float, inputs_rounded: bool):
    """First-order forward error bound of evaluating the SX function ``fn`` in a precision of
    unit roundoff ``unit``, instruction by instruction in CasADi's order (the order the
    generated C follows): Wilkinson's running error analysis.

    Each operation adds ``unit |result|`` (twice that for pow, sin, ...: libm is within 1 ulp)
    to the propagated error of its operands; inputs and constants are rounded by ``unit``
    when ``inputs_rounded`` (the float build reads them in binary32). A comparison or sign
    whose operands lie within their error of the switch point may flip: its error is then
    the full jump. ``args``: one array per input, shape (input size, samples).

    Returns ``(values, bounds)``: lists per output, arrays (output size, samples).
    """
    import casadi as ca

    S = np.asarray(args[0]).shape[-1] if np.ndim(args[0]) == 2 else 1
    ins = [np.asarray(a, float).reshape(fn.size1_in(i) * fn.size2_in(i), S) for i, a in enumerate(args)]
    nw = fn.sz_w()
    V = np.zeros((nw, S))
    E = np.zeros((nw, S))
    outs_v = [np.zeros((fn.nnz_out(i), S)) for i in range(fn.n_out())]
    outs_e = [np.zeros((fn.nnz_out(i), S)) for i in range(fn.n_out())]
    u = unit
    r_in = u if inputs_rounded else 0.0
    with np.errstate(all="ignore"):
        for k in range(fn.n_instructions()):
            op = fn.instruction_id(k)
            i = fn.instruction_input(k)
            o = fn.instruction_output(k)
            if op == ca.OP_INPUT:
                v = ins[i[0]][i[1]]
                V[o[0]], E[o[0]] = v, r_in * np.abs(v)
                continue
            if op == ca.OP_OUTPUT:
                outs_v[o[0]][o[1]], outs_e[o[0]][o[1]] = V[i[0]], E[i[0]]
                continue
            if op == ca.OP_CONST:
                c = fn.instruction_constant(k)
                V[o[0]], E[o[0]] = c, r_in * abs(c)
                continue
            a, ea = V[i[0]], E[i[0]]
            b, eb = (V[i[1]], E[i[1]]) if len(i) > 1 else (None, None)
            if op == ca.OP_ADD:
                v = a + b; e = ea + eb + u * np.abs(v)
            elif op == ca.OP_SUB:
                v = a - b; e = ea + eb + u * np.abs(v)
            elif op == ca.OP_MUL:
                v = a * b; e = np.abs(b) * ea + np.abs(a) * eb + u * np.abs(v)
            elif op == ca.OP_DIV:
                v = a / b; e = ea / np.abs(b) + np.abs(a) * eb / b ** 2 + u * np.abs(v)
            elif op == ca.OP_NEG:
                v = -a; e = ea
            elif op == ca.OP_TWICE:
                v = 2 * a; e = 2 * ea
            elif op == ca.OP_SQ:
                v = a * a; e = 2 * np.abs(a) * ea + u * np.abs(v)
            elif op == ca.OP_INV:
                v = 1 / a; e = ea / a ** 2 + u * np.abs(v)
            elif op == ca.OP_SQRT:
                v = np.sqrt(a); e = np.where(ea == 0, 0.0, ea / (2 * v)) + u * np.abs(v)
            elif op in (ca.OP_CONSTPOW, ca.OP_POW):
                v = a ** b
                e = np.where(ea == 0, 0.0, np.abs(b) * np.abs(a) ** (b - 1) * ea)
                e = e + np.where(eb == 0, 0.0, np.abs(v * np.log(np.abs(a))) * eb) + 2 * u * np.abs(v)
            elif op == ca.OP_SIGN:
                v = np.sign(a); e = np.where((ea > 0) & (np.abs(a) <= ea), 2.0, 0.0)
            elif op == ca.OP_FABS:
                v = np.abs(a); e = ea
            elif op in (ca.OP_FMIN, ca.OP_FMAX):
                v = np.minimum(a, b) if op == ca.OP_FMIN else np.maximum(a, b); e = np.maximum(ea, eb)
            elif op in (ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE):
                f = {ca.OP_LT: np.less, ca.OP_LE: np.less_equal, ca.OP_EQ: np.equal, ca.OP_NE: np.not_equal}[op]
                v = f(a, b).astype(float); e = np.where(np.abs(a - b) <= ea + eb, 1.0, 0.0) * ((ea + eb) > 0)
            elif op == ca.OP_NOT:
                v = (a == 0).astype(float); e = ea
            elif op in (ca.OP_AND, ca.OP_OR):
                v = (np.logical_and(a, b) if op == ca.OP_AND else np.logical_or(a, b)).astype(float)
                e = np.maximum(ea, eb)
            elif op == ca.OP_IF_ELSE_ZERO:
                v = np.where(a != 0, b, 0.0); e = np.where(ea > 0, np.abs(b) + eb, np.where(a != 0, eb, 0.0))
            elif op in (ca.OP_SIN, ca.OP_COS):
                v = np.sin(a) if op == ca.OP_SIN else np.cos(a); e = ea + 2 * u * np.abs(v)
            elif op == ca.OP_EXP:
                v = np.exp(a); e = np.abs(v) * ea + 2 * u * np.abs(v)
            elif op == ca.OP_LOG:
                v = np.log(a); e = ea / np.abs(a) + 2 * u * np.abs(v)
            else:
                raise NotImplementedError(f"running_error_bound: operation {op} not handled")
            V[o[0]], E[o[0]] = v, e
    return outs_v, outs_e
