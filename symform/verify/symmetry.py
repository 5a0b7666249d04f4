"""Symmetries of a scenario, detected from the model, and the table entries they force equal.

A candidate symmetry acts on every drone's state by a signed permutation of the axes
(``roll <-> pitch``, ``roll <-> pitch`` with yaw reflected, ...) or by a permutation of the
drones. It is a symmetry of the scenario when the closed loop's right-hand side is
*equivariant*, ``f(P x, t) = P f(x, t)``, and the initial state is invariant, ``P x_0 = x_0``;
then every trajectory from ``x_0`` satisfies ``x(t) = P x(t)``, so the metrics of
permuted entries are equal. Each part of the model is checked separately, so a failure names
what breaks it: the drones' inertias and bounds, the gains, the leader, the disturbance, the
Coriolis term F, the graph, the initial state.

Checks are numeric (double precision, random points): a part is equivariant when
``max |f(P x) - P f(x)| <= SYM_TOL * (1 + max |f(x)|)`` with ``SYM_TOL = 1e-12`` at 200 random
points (the two sides are the same operations on permuted numbers, so they agree to a few ulps
when the symmetry holds, and differ by O(1) relative amounts when it does not). Drone
permutations are searched exhaustively among graph automorphisms (N <= 8).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..layout import AXES
from ..model import coriolis

__all__ = ["Candidate", "SymmetryResult", "AXIS_CANDIDATES", "detect", "forced_equal", "compare_tables", "SYM_TOL"]

SYM_TOL = 1e-12


@dataclass(frozen=True)
class Candidate:
    """A signed axis permutation: new axis k takes ``sign[k] * old[perm[k]]``."""

    name: str
    perm: tuple
    sign: tuple

    def apply3(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v)
        return np.asarray(self.sign) * v[..., list(self.perm)]


AXIS_CANDIDATES = (
    Candidate("roll <-> pitch", (1, 0, 2), (1, 1, 1)),
    Candidate("roll <-> pitch, yaw reflected", (1, 0, 2), (1, 1, -1)),
    Candidate("roll <-> yaw", (2, 1, 0), (1, 1, 1)),
    Candidate("pitch <-> yaw", (0, 2, 1), (1, 1, 1)),
    Candidate("roll -> pitch -> yaw", (2, 0, 1), (1, 1, 1)),
)


@dataclass(frozen=True)
class SymmetryResult:
    """One candidate: per part, the relative residual, and the verdict (``holds`` / ``fails``)."""

    name: str
    kind: str                   # "axes" or "drones"
    parts: dict                 # part -> relative residual
    holds: bool
    broken_by: tuple
    mapping: tuple              # axes: perm; drones: permutation of 1..N

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "parts": self.parts, "holds": self.holds,
                "broken_by": list(self.broken_by), "mapping": list(self.mapping)}


def _rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / (1.0 + np.max(np.abs(b))))


def _axis_parts(sc, cand: Candidate, rng, n: int) -> dict:
    P = cand.apply3
    parts = {}
    J = np.array([d.inertia for d in sc.drones])
    parts["inertia J"] = _rel(J[:, list(cand.perm)], J)                        # J permutes (signs do not act)
    lo = np.array([d.u_lower for d in sc.drones])
    hi = np.array([d.u_upper for d in sc.drones])
    s = np.asarray(cand.sign)
    lo_new = np.where(s > 0, lo[:, list(cand.perm)], -hi[:, list(cand.perm)])
    hi_new = np.where(s > 0, hi[:, list(cand.perm)], -lo[:, list(cand.perm)])
    parts["torque bounds"] = max(_rel(lo_new, lo), _rel(hi_new, hi))
    gains = []
    for g in sc.gains:
        for name in g.NAMES:
            v = np.asarray(getattr(g, name))
            gains.append(_rel(v[list(cand.perm)], v))
    parts["gains"] = max(gains)
    rho = sc.differentiator.rho_array
    parts["differentiator rho"] = _rel(rho[:, list(cand.perm)], rho)
    ts = rng.uniform(0, sc.sim.horizon, n)
    lead = sc.leader.function().map(n)
    th0 = np.array(lead(ts.reshape(1, -1))[0]).T                               # (n, 3)
    parts["leader"] = _rel(P(th0), th0)
    th, om = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    dist = sc.disturbance.function().map(n)
    d = np.array(dist(th.T, om.T, ts.reshape(1, -1))).T
    d_p = np.array(dist(P(th).T, P(om).T, ts.reshape(1, -1))).T
    parts["disturbance"] = _rel(d_p, P(d))
    w, J0 = ca.SX.sym("w", 3), ca.SX.sym("J", 3)
    fF = ca.Function("F", [w, J0], [coriolis(w, J0)]).map(n)
    Jd = np.tile(sc.drones[0].inertia, (n, 1))
    F = np.array(fF(om.T, Jd.T)).T
    F_p = np.array(fF(P(om).T, Jd.T)).T                                        # the same drone, state permuted
    parts["Coriolis F (drone 1's J)"] = _rel(F_p, P(F))
    parts["initial state"] = max(_rel(P(sc.theta0), sc.theta0), _rel(P(sc.omega0), sc.omega0))
    return parts


def _formation_check(sc, cand: Candidate, rng, n: int) -> float:
    """``f(P x, t) = P f(x, t)`` for the whole closed loop (SIDO) at random states and times."""
    f = sc.formation(sc.protocols[0].name, with_faults=False)
    lay = f.layout
    size = lay.size
    idx = np.arange(size)
    sign = np.ones(size)
    for i in range(1, f.n + 1):
        for fld in lay.block:
            sl = lay.slice(i, fld.name)
            base = np.arange(sl.start, sl.stop)
            idx[base] = base[list(cand.perm)]
            sign[base] = cand.sign
    worst = 0.0
    for _ in range(n):
        x = rng.normal(size=size) * 0.1
        t = rng.uniform(0, sc.sim.horizon)
        fx = np.array(f.rhs_xdot(x, t)).ravel() if hasattr(f, "rhs_xdot") else np.array(f.rhs(x, t)[0]).ravel()
        fpx = np.array(f.rhs_xdot(sign * x[idx], t)).ravel()
        worst = max(worst, _rel(fpx, sign * fx[idx]))
    return worst


def _automorphisms(sc) -> list[tuple]:
    top = sc.topology
    n = top.n
    if n > 8:
        return []
    A, b = top.adjacency, top.pinning
    out = []
    for perm in itertools.permutations(range(n)):
        if list(perm) == list(range(n)):
            continue
        p = np.array(perm)
        if not (np.array_equal(A[np.ix_(p, p)], A) and np.array_equal(b[p], b)):
            continue
        same = all(sc.drones[i] == sc.drones[perm[i]] and sc.gains[i] == sc.gains[perm[i]]
                   and np.array_equal(sc.theta0[i], sc.theta0[perm[i]])
                   and np.array_equal(sc.omega0[i], sc.omega0[perm[i]]) for i in range(n))
        if same:
            out.append(tuple(int(k) + 1 for k in perm))
    return out


def detect(sc, points: int = 200, seed: int = 0, formation_points: int = 5) -> list[SymmetryResult]:
    """Every candidate symmetry of ``sc`` with its per-part residuals (see module docstring)."""
    rng = np.random.default_rng(seed)
    out = []
    for cand in AXIS_CANDIDATES:
        parts = _axis_parts(sc, cand, rng, points)
        parts["closed loop f(Px) = P f(x)"] = _formation_check(sc, cand, rng, formation_points)
        broken = tuple(k for k, v in parts.items() if v > SYM_TOL)
        out.append(SymmetryResult(cand.name, "axes", parts, not broken, broken, cand.perm))
    autos = _automorphisms(sc)
    out.append(SymmetryResult("graph automorphisms (drone permutations)", "drones",
                              {"automorphisms found": float(len(autos))}, bool(autos),
                              () if autos else ("the graph with its weights and pinning, the drones, gains and "
                                                "initial states admit no permutation but the identity",),
                              tuple(autos)))
    return out


def forced_equal(results: list[SymmetryResult], drones=(2, 4)) -> list[tuple]:
    """Table entries forced equal: pairs ((drone, axis), (drone, axis)) by the symmetries that hold."""
    pairs = set()
    for r in results:
        if not r.holds:
            continue
        if r.kind == "axes":
            for d in drones:
                for k in range(3):
                    j = r.mapping[k]
                    if j != k:
                        pairs.add(tuple(sorted(((d, AXES[k]), (d, AXES[j])))))
        else:
            for perm in r.mapping:
                for d in drones:
                    e = perm[d - 1]
                    if e != d:
                        for ax in AXES:
                            pairs.add(tuple(sorted(((d, ax), (e, ax)))))
    return sorted(pairs)


def compare_tables(measured: dict, paper: dict, drones=(2, 4)) -> list[dict]:
    """Spread across roll/pitch/yaw of each (protocol, drone) entry: ours and the paper's.

    ``measured`` / ``paper``: protocol -> drone -> (roll, pitch, yaw). Returns rows with the
    relative spreads ``(max - min)/max`` and the roll/pitch difference.
    """
    rows = []
    for proto, per in paper.items():
        if proto not in measured:
            continue
        for d in drones:
            m, p = np.asarray(measured[proto][d], float), np.asarray(per[d], float)
            rows.append({"protocol": proto, "drone": d,
                         "ours": m.tolist(), "paper": p.tolist(),
                         "ours_spread": float((m.max() - m.min()) / m.max()) if m.max() > 0 else 0.0,
                         "paper_spread": float((p.max() - p.min()) / p.max()) if p.max() > 0 else 0.0,
                         "ours_roll_pitch": float(abs(m[0] - m[1]) / max(m[0], m[1], 1e-300)),
                         "paper_roll_pitch": float(abs(p[0] - p[1]) / max(p[0], p[1], 1e-300))})
    return rows

