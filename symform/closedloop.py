"""The closed-loop formation: one per-drone kernel mapped over N drones, coupled by the graph.

The coupling enters only through weighted neighbour sums (``s_theta = sum_j a_ij Theta_j``
and the like), formed as sparse products ``Theta A^T`` of 3 x N matrices, so the symbolic
size is linear in N (see TRAPS.md: a flat expression does not scale).

Neighbour accelerations and the algebraic loop
----------------------------------------------
``Omega_id'`` contains ``sum_j a_ij Omega_j'`` and, in the ``exact`` and ``estimated`` modes,
``Omega_j' = F_j + D_j (or D^_j) + G_j sat(U_j)`` depends on the neighbours' torques of the
same instant: ``U`` solves ``U = q + g (A (base + G sat(U)))`` (``u_cmd`` is affine in the
neighbours' accelerations, :attr:`symform.law.DroneLaw.u_affine`). The loop is solved, never
evaluated with stale values:

* acyclic graph: the coupling matrix is nilpotent, so ``longest_path`` Jacobi sweeps from
  ``U = q`` give the exact solution (a drone at depth k is exact after k sweeps);
* graph with cycles: the map is a contraction when the spectral radius ``r`` of
  ``|g| A |G|`` (per axis) is below 1 (it is for identical drones under Assumption 4, since
  ``C^{-1}A`` then has ``r < 1``); we sweep until ``r^k < 1e-15`` and output the fixed-point
  residual, which the simulator checks. With ``r >= 1`` we refuse with
  :class:`~symform.errors.AlgebraicLoopError`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .errors import AlgebraicLoopError, ParameterError
from .graph import Topology
from .law import DroneLaw, Gains, LawConfig, SIGNALS
from .layout import Block, FormationLayout
from .model import Disturbance, DroneParams, Leader
from .observer import DifferentiatorConfig

__all__ = ["Formation", "SIGNAL_BLOCK", "SHARED_SIGNALS"]

#: Per-drone output signals of the closed loop: the law's signals plus the two errors the
#: paper's tables use.
SIGNAL_BLOCK = Block([(f.name, f.size, f.doc, f.unit) for f in SIGNALS] + [
    ("track_err", 3, "Theta_i - Theta_0", "rad"),
    ("consistency", 1, "sqrt(sum_j a_ij |Theta_i - Theta_j|^2)", "rad"),
])
SHARED_SIGNALS = Block([
    ("theta0", 3, "leader attitude Theta_0", "rad"),
    ("dtheta0", 3, "leader rate Theta_0'", "rad/s"),
    ("loop_residual", 1, "max |U - (q + g s_domega(U))| of the algebraic-loop solve", "N m"),
])

FIXED_POINT_TOL = 1e-15
MAX_SWEEPS = 2000


class Formation:
    """The closed loop of N followers under one law configuration (the *what*).

    Parameters
    ----------
    topology : Topology
    drones : sequence of DroneParams, length N (or one, used for all)
    gains : sequence of Gains, length N (or one, used for all)
    leader : Leader
    disturbance : Disturbance
    law : LawConfig
    differentiator : DifferentiatorConfig

    Attributes
    ----------
    layout : FormationLayout
        The flat state: drone after drone, fields of :attr:`law` ``.state``.
    signal_layout : FormationLayout
        The flat output signals (:data:`SIGNAL_BLOCK` per drone, then :data:`SHARED_SIGNALS`).
    rhs : casadi.Function
        ``(x, t) -> (xdot, signals)`` of the whole formation.
    sweeps : int
        Jacobi sweeps used to solve the algebraic loop (0 when there is none).
    """

    def __init__(self, topology: Topology, drones, gains, leader: Leader, disturbance: Disturbance,
                 law: LawConfig, differentiator: DifferentiatorConfig):
        n = topology.n
        self.topology = topology
        self.drones = _per_drone("drones", drones, n, DroneParams)
        self.gains = _per_drone("gains", gains, n, Gains)
        self.leader = leader
        self.disturbance = disturbance
        self.config = law
        self.differentiator = differentiator
        self.law = DroneLaw(law, differentiator)
        self.layout = FormationLayout(self.law.state, n)
        self.signal_layout = FormationLayout(SIGNAL_BLOCK, n, SHARED_SIGNALS)
        self.param_matrix = np.column_stack([
            self.law.param_vector(self.drones[i], self.gains[i], topology.in_degree[i], topology.pinning[i])
            for i in range(n)])
        self.sweeps, self.contraction = self._loop_plan()
        self.rhs = self._build_rhs()

    # ------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.topology.n

    def _loop_plan(self) -> tuple[int, float]:
        """Number of Jacobi sweeps for the neighbour-acceleration loop, and its contraction rate."""
        topo = self.topology
        if self.config.omega_dot == "none" or not np.any(topo.adjacency > 0):
            return 0, 0.0
        if topo.is_acyclic:
            return topo.longest_path, 0.0
        # |g_ik| a_ij |G_jk| per axis k; g = dU/ds_domega from the law itself.
        P = self.param_matrix
        g = np.abs(np.array(self.law.u_affine.map(self.n)(
            np.zeros((self.layout.block.size, self.n)), np.zeros((9, self.n)),
            np.zeros((9, self.n)), P)[1]))
        J = P[self.law.params.slice("inertia"), :]
        r = 0.0
        for k in range(3):
            M = g[k][:, None] * topo.adjacency * (1.0 / J[k])[None, :]
            r = max(r, float(np.max(np.abs(np.linalg.eigvals(M)))))
        if r >= 1.0 - 1e-12:
            raise AlgebraicLoopError(
                f"the neighbour-acceleration coupling U = q + g A (F + D + G sat(U)) around the cycle "
                f"{' → '.join(map(str, topo.cycle()))} is not a contraction (spectral radius {r:.4g} >= 1), "
                f"so Omega_id' cannot be formed from the same-instant accelerations in mode "
                f"{self.config.omega_dot!r}; use omega_dot = 'none', or a graph without this cycle")
        sweeps = int(math.ceil(math.log(FIXED_POINT_TOL) / math.log(max(r, 1e-300)))) + 2
        if sweeps > MAX_SWEEPS:
            raise AlgebraicLoopError(
                f"the neighbour-acceleration loop on cycle {' → '.join(map(str, topo.cycle()))} contracts "
                f"too slowly (spectral radius {r:.6f}: {sweeps} sweeps needed, at most {MAX_SWEEPS} allowed)")
        return sweeps, r

    def _build_rhs(self) -> ca.Function:
        law, lay, n = self.law, self.layout, self.n
        nxi = lay.block.size
        x = ca.MX.sym("x", lay.size)
        t = ca.MX.sym("t")
        X = ca.reshape(x, nxi, n)
        rows = lambda name: law.state.slice(name)  # noqa: E731 - index arithmetic via the Block
        theta = X[rows("theta"), :]
        omega = X[rows("omega"), :]
        AT = _sparse(self.topology.adjacency.T)
        s_theta = ca.mtimes(theta, AT)
        s_omega = ca.mtimes(omega, AT)
        th0, dth0, ddth0 = self.leader.function()(t)
        lead = ca.repmat(ca.vertcat(th0, dth0, ddth0), 1, n)
        D = self.disturbance.function().map(n)(theta, omega, ca.repmat(t, 1, n))
        P = ca.DM(self.param_matrix)
        pr = lambda name: self.param_matrix[law.params.slice(name), :]  # noqa: E731
        G = ca.DM(1.0 / pr("inertia"))
        lo, hi = ca.DM(pr("u_lower")), ca.DM(pr("u_upper"))
        zeros3 = ca.MX.zeros(3, n)

        residual = ca.MX(0)
        if self.sweeps == 0:
            s_domega = zeros3
        else:
            q, g = law.u_affine.map(n)(X, ca.vertcat(s_theta, s_omega, zeros3), lead, P)
            if self.config.omega_dot == "exact":
                d_tx = D
            elif self.config.observer:
                d_tx = X[rows("d_hat"), :]
            else:
                d_tx = zeros3
            base = _coriolis_matrix(omega, pr("inertia")) + d_tx
            u = q
            for _ in range(self.sweeps):
                s_domega = ca.mtimes(base + G * ca.fmin(ca.fmax(u, lo), hi), AT)
                u = q + g * s_domega
            s_domega = ca.mtimes(base + G * ca.fmin(ca.fmax(u, lo), hi), AT)
            residual = ca.mmax(ca.fabs(q + g * s_domega - u))
        nbr = ca.vertcat(s_theta, s_omega, s_domega)
        outs = law.kernel.map(n)(X, nbr, lead, P, D)
        sig = dict(zip(["xdot"] + list(law.signals.names), outs))
        sig["track_err"] = theta - ca.repmat(th0, 1, n)
        sig["consistency"] = self._consistency(theta)
        per_drone = ca.vertcat(*[sig[f.name] for f in SIGNAL_BLOCK])
        signals = ca.vertcat(ca.reshape(per_drone, -1, 1), th0, dth0, residual)
        xdot = ca.reshape(sig["xdot"], -1, 1)
        return ca.Function("formation_rhs", [x, t], [xdot, signals], ["x", "t"], ["xdot", "signals"])

    def _consistency(self, theta):
        """``sqrt(sum_j a_ij |Theta_i - Theta_j|^2)`` per drone, edge by edge (no cancellation)."""
        A = self.topology.adjacency
        ii, jj = np.nonzero(A)
        n = self.n
        if len(ii) == 0:
            return ca.MX.zeros(1, n)
        e = len(ii)
        inc = np.zeros((n, e))
        inc[ii, np.arange(e)] = 1.0
        inc[jj, np.arange(e)] = -1.0
        inc = _sparse(inc)
        diff = ca.mtimes(theta, inc)                         # 3 x E: Theta_i - Theta_j per edge
        w = np.zeros((e, n))
        w[np.arange(e), ii] = A[ii, jj]
        w = _sparse(w)
        return ca.sqrt(ca.mtimes(ca.sum1(diff * diff), w))   # 1 x N

    # ------------------------------------------------------------------
    def initial_state(self, theta, omega, t0: float = 0.0) -> np.ndarray:
        """The flat initial state from attitudes and rates (each shape (N, 3)).

        Auxiliary states start at 0; observer states follow :attr:`LawConfig.observer_init`.
        """
        theta = np.broadcast_to(np.asarray(theta, dtype=float), (self.n, 3))
        omega = np.broadcast_to(np.asarray(omega, dtype=float), (self.n, 3))
        x0 = self.layout.pack({"theta": theta, "omega": omega})
        if self.config.observer and self.config.observer_init == "consistent":
            sig = np.array(self.rhs(x0, t0)[1]).ravel()
            e_omega = self.signal_layout.get(sig, "e_omega")
            x0 = self.layout.pack({"theta": theta, "omega": omega, "z_omega": e_omega})
            # mu_0(0) = Z(0) - E~_omega(0) = 0, and z_0(0) = mu_0(0) = 0.
        return x0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Torque bounds, each shape (N, 3)."""
        return (np.array([d.u_lower for d in self.drones]), np.array([d.u_upper for d in self.drones]))


def _coriolis_matrix(omega, inertia: np.ndarray):
    """F for all drones at once (3 x N): the model's single F, mapped over the columns."""
    from .model import coriolis

    w = ca.MX.sym("w", 3)
    J = ca.MX.sym("J", 3)
    f = ca.Function("coriolis", [w, J], [coriolis(w, J)])
    return f.map(omega.shape[1])(omega, ca.DM(inertia))


def _sparse(M: np.ndarray) -> ca.DM:
    """A CasADi sparse constant with the structural nonzeros of ``M``."""
    r, c = np.nonzero(M)
    order = np.lexsort((r, c))               # CasADi stores nonzeros column by column
    r, c = r[order], c[order]
    sp = ca.Sparsity.triplet(M.shape[0], M.shape[1], r.tolist(), c.tolist())
    return ca.DM(sp, M[r, c].astype(float))


def _per_drone(name, value, n, cls):
    if isinstance(value, cls):
        return (value,) * n
    value = tuple(value)
    if len(value) == 1:
        return value * n
    if len(value) != n:
        raise ParameterError(f"{name}: expected one {cls.__name__} or {n} (one per drone), received {len(value)}")
    for i, v in enumerate(value):
        if not isinstance(v, cls):
            raise ParameterError(f"{name}[{i + 1}]: expected a {cls.__name__}, received {type(v).__name__}")
    return value
