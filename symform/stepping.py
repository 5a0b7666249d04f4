"""The pieces of one fixed integration step, shared by its two implementations (the *how*).

:mod:`symform.simulate` couples these per-drone pieces in a CasADi graph (MX, the reference, and
the virtual machine's path); :mod:`symform.native_step` couples the same SX functions in C (the
compiled path). What is written once here: the explicit Runge-Kutta tableau (:data:`TABLEAU`), the
per-drone stage kernels with the stage arithmetic fused in (:func:`stage_kernels`), the layout of
what a run carries between steps (:class:`Memory`) and the envelope record's update
(:func:`envelope_update`).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .layout import Block, FormationLayout, Segments
from .metrics import agg_block

__all__ = ["TABLEAU", "stage_kernels", "ENVELOPE_BLOCK", "Memory", "envelope_update"]

#: Explicit stages: ``(c_i, weight of k_i in the combination)``; the step is
#: ``x + dt * sum(w_i k_i) / sum(w_i)`` with ``k_i = f(x + c_i dt k_(i-1), t + c_i dt)``.
TABLEAU = {"rk4": ((0.0, 1.0), (0.5, 2.0), (0.5, 2.0), (1.0, 1.0)), "euler": ((0.0, 1.0),)}


def stage_kernels(formation, dt: float, method: str) -> list[ca.Function]:
    """Per-drone kernels of the integrator's stages, the stage arithmetic fused in.

    Stage ``i`` takes the drone's stage state, its neighbour sums, ..., then (for ``i > 0``)
    its base state ``x`` and running sum ``K = sum_(j<i) w_j k_j``, and returns
    ``(next stage state, tx, K + w_i k_i[, signals])``; the last stage returns the drone's
    new state ``x + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` (RK4) in place of the next stage state.
    Evaluated drone by drone in the mapped loop, the RK arithmetic needs no formation-wide
    passes over the state.
    """
    tab = TABLEAU[method]
    total = sum(w for _, w in tab)
    out = []
    for i, (_, w) in enumerate(tab):
        kern = formation.drone_kernel(signals=(i == 0))
        ins = kern.sx_in()
        res = kern.call(ins)
        xs, k_i, tx = ins[0], res[0], res[1]
        if i == 0:
            xb, K = xs, None
            extra_in = []
        else:
            xb, K = ca.SX.sym("x_base", xs.numel()), ca.SX.sym("K", xs.numel())
            extra_in = [xb, K]
        K_next = w * k_i if K is None else K + (w * k_i if w != 1.0 else k_i)
        if i + 1 < len(tab):
            nxt = xb + (tab[i + 1][0] * dt) * k_i               # the next stage's state
        else:
            nxt = xb + (dt / total) * K_next if total != 1.0 else xb + dt * K_next
        outs = [nxt, tx, K_next] + ([res[2]] if i == 0 else [])
        names = ["x_next", "tx", "K_next"] + (["signals"] if i == 0 else [])
        out.append(ca.Function(f"stage{i + 1}", ins + extra_in, outs,
                               [kern.name_in(j) for j in range(kern.n_in())]
                               + (["x_base", "K"] if i else []), names, {"cse": True}))
    return out


#: ``[Theta; Omega]`` of one drone: the entries an :class:`Envelope` bounds (flat codes drone-major).
ENVELOPE_BLOCK = Block([("theta", 3, "attitude", "rad"), ("omega", 3, "rates", "rad/s")])


class Memory:
    """What a run carries between steps besides ``x`` and ``k`` (faults, envelope): ``mem``.

    ``buf``: the delay line, ``d`` slots of every drone's ``[Theta_m; Omega_m; tx]`` (9 N each),
    newest first; ``hold``: the held attitudes (3 N); ``env``: the envelope record
    ``[left, t, index, value]`` (``left`` 0/1; ``t`` the first time outside, ``index`` the
    flat entry of :data:`ENVELOPE_BLOCK` per drone, ``value`` its value; -1 before); each may be
    empty. :attr:`z` lays out a step's ``[x; agg; k; mem]``, :attr:`y` a chunk's ``[x; k; mem]``.
    """

    def __init__(self, formation, dt: float, envelope):
        n = formation.n
        faults = formation.faults
        self.kd = faults.delay.steps(dt) if faults is not None and faults.delay is not None else 0
        self.layout = Segments([("buf", 9 * n * self.kd), ("hold", 3 * n if faults is not None else 0),
                                ("env", 4 if envelope is not None else 0)])
        self.buf, self.hold, self.env = (self.layout.slice(k) for k in ("buf", "hold", "env"))
        self.size = self.layout.size
        nx = formation.layout.size
        self.nagg = agg_block(formation.signal_layout.block).size * n
        self.z = Segments([("x", nx), ("agg", self.nagg), ("k", 1), ("mem", self.size)])
        self.y = Segments([("x", nx), ("k", 1), ("mem", self.size)])
        self.flag = self.y.slice("mem").start + self.env.start if envelope is not None else None

    def initial(self, formation, x0: np.ndarray) -> np.ndarray:
        """``y`` at the start: ``x0``, step 0, the delay line filled with the initial state at rest,
        the hold at the initial attitude, no exit from the envelope."""
        st, n = formation.law.state, formation.n
        X = np.asarray(x0, dtype=float).reshape(n, st.size).T
        slot = np.vstack([X[st.slice("theta")], X[st.slice("omega")], np.zeros((3, n))]).T.ravel()
        parts = [x0, [0.0], np.tile(slot, self.kd)]
        if self.layout.length("hold"):
            parts.append(X[st.slice("theta")].T.ravel())
        if self.layout.length("env"):
            parts.append(np.array([0.0, -1.0, -1.0, 0.0]))
        return np.concatenate(parts)


def envelope_update(formation, x_next, t_next, e, envelope):
    """The envelope record after a step: the first entry of ``[Theta; Omega]`` outside its bound."""
    n, st = formation.n, formation.law.state
    X = ca.reshape(x_next, st.size, n)
    lay = FormationLayout(ENVELOPE_BLOCK, n)
    vals, bounds, codes = [], [], []
    for name, bound in (("theta", envelope.theta), ("omega", envelope.omega)):
        if bound is None:
            continue
        vals.append(ca.reshape(X[st.slice(name), :], -1, 1))               # drone-major: drone, axis
        bounds += [bound] * (3 * n)
        codes += lay.indices(name).ravel().tolist()
    v = ca.vertcat(*vals)
    out = ca.fabs(v) > ca.DM(bounds)
    code = ca.DM(codes)
    big = float(lay.size + 1)
    first = ca.mmin(ca.if_else(out, code, ca.DM.ones(len(codes)) * big))
    left = ca.mmax(out)
    value = ca.sum1(ca.if_else(code == first, v, ca.DM.zeros(len(codes))))
    was = e[0]
    return ca.vertcat(ca.fmax(was, left),
                      ca.if_else(was, e[1], ca.if_else(left, t_next, -1.0)),
                      ca.if_else(was, e[2], ca.if_else(left, first, -1.0)),
                      ca.if_else(was, e[3], ca.if_else(left, value, 0.0)))
