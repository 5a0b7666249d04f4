"""The closed-loop formation: one per-drone kernel mapped over N drones, coupled by the graph.

The coupling enters only through weighted neighbour sums (``s_theta = sum_j a_ij Theta_j``
and the like), formed as sparse products ``Theta A^T`` of 3 x N matrices, so the symbolic
size is linear in N (a flat SX expression does not scale: at N = 256 drones it gave ~300k lines of C, 138 s and
2.4 GB to compile, and ran slower per step).

Neighbour accelerations and the algebraic loop
----------------------------------------------
``Omega_id'`` contains ``sum_j a_ij Omega_j'`` and, in the ``exact`` and ``estimated`` modes,
``Omega_j' = F_j + D_j (or D^_j) + G_j sat(U_j)`` depends on the neighbours' torques of the
same instant: ``U`` solves ``U = q + g (A (base + G sat(U)))`` (``u_cmd`` is affine in the
neighbours' accelerations, :attr:`symform.law.DroneLaw.u_affine`). The loop is solved, never
evaluated with stale values:

* acyclic graph: the drones are evaluated **level by level** (a drone's level is the length
  of the longest follower path into it); each level receives the exact same-instant
  accelerations of the levels below it (Gauss-Seidel in topological order), so the solution
  is exact with no iteration and no residual. :attr:`Formation.sweeps` is the number of
  levels after the first (the longest path): the Jacobi sweeps from ``U = q`` that would
  reach the same solution, since the coupling matrix is nilpotent;
* graph with cycles: the map is a contraction when the spectral radius ``r`` of
  ``|g| A |G|`` (per axis) is below 1 (it is for identical drones under Assumption 4, since
  ``C^{-1}A`` then has ``r < 1``); we sweep until ``r^k < 1e-15`` and output the fixed-point
  residual, which the simulator checks. With ``r >= 1`` we refuse with
  :class:`~symform.errors.AlgebraicLoopError`.

The solvers (levels, sweeps, the contraction rate) are :mod:`symform.coupling`; the closed loop
uses them for the fault-free graph and, on the union of a fault schedule's graphs, for faults.

Speed
-----
The per-drone kernel (:meth:`Formation.drone_kernel`) is the law's SX with the parameters
every drone shares substituted as constants and common subexpressions merged; only the
parameters that differ between drones (usually ``deg`` and ``b``) stay inputs.
:meth:`Formation.couple` maps a kernel over each level (a plain serial ``map``), forms the
neighbour sums as dense-times-sparse products (CasADi's fast kernel for that case; the
generic sparse product is several times slower), and can hand results on split by level so
that an integrator's stages pass them along without formation-wide copies
(:mod:`symform.simulate` fuses the RK stage arithmetic into the kernels this way).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .coupling import (LevelBlocks, LevelPlan, columns, dense_times_sparse, edge_consistency, jacobi_plan,
                       jacobi_sweeps, levels_of, sparse_constant)
from .errors import ParameterError, ProblemList, Text, real_array
from .graph import Topology
from .law import DroneLaw, Gains, LawConfig, SIGNALS
from .layout import AXES, Block, FormationLayout, nonzeros
from .model import Disturbance, DroneParams, Leader
from .observer import DifferentiatorConfig
from .options import OmegaDot

__all__ = ["Formation", "SIGNAL_BLOCK", "SHARED_SIGNALS", "FAULT_SIGNAL_BLOCK", "edge_consistency"]

#: Per-drone output signals of the closed loop: the law's signals plus the two errors the
#: paper's tables use.
SIGNAL_BLOCK = Block([(f.name, f.size, f.doc, f.unit) for f in SIGNALS] + [
    ("track_err", 3, "Theta_i - Theta_0", "rad"),
    ("consistency", 1, "sqrt(sum_j a_ij |Theta_i - Theta_j|^2)", "rad"),
])
def _fault_signal_block() -> Block:
    from .faults import FAULT_SIGNALS

    return Block([(f.name, f.size, f.doc, f.unit) for f in SIGNAL_BLOCK] + list(FAULT_SIGNALS))


SHARED_SIGNALS = Block([
    ("theta0", 3, "leader attitude Theta_0", "rad"),
    ("dtheta0", 3, "leader rate Theta_0'", "rad/s"),
    ("loop_residual", 1, "max |U - (q + g s_domega(U))| of the algebraic-loop solve", "N m"),
])

#: Per-drone signals of a formation with faults: :data:`SIGNAL_BLOCK` and :data:`symform.faults.FAULT_SIGNALS`.
FAULT_SIGNAL_BLOCK = _fault_signal_block()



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
    faults : sequence of faults or FaultSchedule, optional
        Faults in flight (:mod:`symform.faults`). Without them (the default) the formation is
        exactly the fault-free one. With them, :meth:`drone_kernel` is the fault kernel
        (:func:`symform.faults.fault_kernel`), the coupling uses the time-varying weights
        (:meth:`fault_couple`), the signals gain :data:`symform.faults.FAULT_SIGNALS`, and the
        formation is simulated by the fixed-step methods of :mod:`symform.simulate`, which hold
        the fault state (delay line, attitude hold) between steps.

    Attributes
    ----------
    layout : FormationLayout
        The flat state: drone after drone, fields of :attr:`law` ``.state``.
    signal_layout : FormationLayout
        The flat output signals (:data:`SIGNAL_BLOCK` per drone, then :data:`SHARED_SIGNALS`).
    rhs : casadi.Function
        ``(x, t) -> (xdot, signals)`` of the whole formation.
    sweeps : int
        Jacobi sweeps used to solve the algebraic loop on graphs with cycles; on acyclic
        graphs the levels after the first (the longest path), which the level-by-level
        solve replaces exactly; 0 when there is no loop.
    loop_method : str
        ``"none"``, ``"levels"`` (acyclic) or ``"jacobi"`` (cycles); with a delay fault
        ``"delayed"`` (the delayed accelerations are known: no loop).
    faults : FaultSchedule or None
        The fault schedule (``None``: no faults).
    """

    def __init__(self, topology: Topology, drones, gains, leader: Leader, disturbance: Disturbance,
                 law: LawConfig, differentiator: DifferentiatorConfig, faults=()):
        p = ProblemList("formation")
        for name, value, cls in (("topology", topology, Topology), ("leader", leader, Leader),
                                 ("disturbance", disturbance, Disturbance), ("law", law, LawConfig),
                                 ("differentiator", differentiator, DifferentiatorConfig)):
            if not isinstance(value, cls):
                p.add(name, f"a {cls.__module__}.{cls.__name__}", Text(type(value).__name__))
        n = topology.n if isinstance(topology, Topology) else 0
        drones = _per_drone("drones", drones, n, DroneParams, p)
        gains = _per_drone("gains", gains, n, Gains, p)
        p.raise_if_any(ParameterError)
        self.topology = topology
        self.drones = drones
        self.gains = gains
        self.leader = leader
        self.disturbance = disturbance
        self.config = law
        self.differentiator = differentiator
        self.law = DroneLaw(law, differentiator)
        self.layout = FormationLayout(self.law.state, n)
        self.param_matrix = np.column_stack([
            self.law.param_vector(self.drones[i], self.gains[i], topology.in_degree[i], topology.pinning[i])
            for i in range(n)])
        self.faults = _schedule(faults, topology)
        if self.faults is None:
            self.signal_layout = FormationLayout(SIGNAL_BLOCK, n, SHARED_SIGNALS)
            self.sweeps, self.contraction = self._loop_plan()
            self.loop_method = ("none" if self.sweeps == 0 else "levels" if topology.is_acyclic else "jacobi")
            self._kernels = self._drone_functions()
            self._plan = LevelPlan(self)
        else:
            self._init_faults()
        self.rhs = self._build_rhs(signals=True)
        self.rhs_xdot = self._build_rhs(signals=False)
        if self.faults is not None:
            self.faults.warn_unreachable()

    # ------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.topology.n

    def _loop_plan(self) -> tuple[int, float]:
        """Number of Jacobi sweeps for the neighbour-acceleration loop, and its contraction rate."""
        topo = self.topology
        if not OmegaDot(self.config.omega_dot).couples or not np.any(topo.adjacency > 0):
            return 0, 0.0
        if topo.is_acyclic:
            return topo.longest_path, 0.0
        where = "around the cycle " + " → ".join(map(str, topo.cycle()))
        return jacobi_plan(self.law, [(self.param_matrix, topo.adjacency, np.ones((self.n, 3)))],
                           self.config.omega_dot, where)

    def _drone_functions(self):
        """Per-drone SX functions ``(x, s_to, s_domega, leader, p, t) -> ...`` for the mapped formation.

        ``s_to = [s_theta; s_omega]`` and ``s_domega`` are the neighbour sums. ``light`` returns
        ``(xdot, tx)``; ``full`` takes the drone's consistency error as a seventh input and
        returns ``(xdot, tx, signals)``, ``signals`` its block of :data:`SIGNAL_BLOCK`. ``tx`` is what the
        drone transmits as its acceleration ``Omega_i'`` (:attr:`LawConfig.omega_dot`). The
        disturbance is evaluated inside the kernel, from the drone's own state and ``t``.

        Parameters that every drone shares (identical rows of :attr:`param_matrix`) are
        substituted as constants, so the kernel is specialised (constants folded, common
        subexpressions merged); only the rows that differ between drones (usually ``deg``
        and ``b``) stay inputs, in :attr:`param_rows`.
        """
        law = self.law
        st = law.state
        P = self.param_matrix
        varying = np.nonzero(np.any(P != P[:, :1], axis=1))[0]
        self.param_rows = varying
        xs = ca.SX.sym("x", st.size)
        s_to = ca.SX.sym("s_to", 6)
        s_do = ca.SX.sym("s_domega", 3)
        ld = ca.SX.sym("leader", law.LEADER.size)
        pv = ca.SX.sym("p", len(varying))
        t = ca.SX.sym("t")
        p = ca.SX(ca.DM(P[:, 0]))
        for k, r in enumerate(varying):
            p[int(r)] = pv[k]
        d = self.disturbance.function()(xs[st.slice("theta")], xs[st.slice("omega")], t)
        names = ["xdot", "accel", "f", "g"] + [f.name for f in law.signals]
        e = dict(zip(names, law.function(names)(xs, ca.vertcat(s_to, s_do), ld, p, d)))
        tx = OmegaDot(self.config.omega_dot).transmitted(e["accel"], e["f"], e["g"], e["u_sat"], e["d_hat"])
        e["track_err"] = xs[st.slice("theta")] - ld[law.LEADER.slice("theta0")]
        e["consistency"] = ca.SX.sym("consistency")
        sig = ca.vertcat(*[e[f.name] for f in SIGNAL_BLOCK])
        ins, names_in = [xs, s_to, s_do, ld, pv, t], ["x", "s_to", "s_domega", "leader", "p", "t"]
        opts = {"cse": True}
        light = ca.Function("drone_xdot", ins, [e["xdot"], tx], names_in, ["xdot", "tx"], opts)
        full = ca.Function("drone_full", ins + [e["consistency"]], [e["xdot"], tx, sig],
                           names_in + ["consistency"], ["xdot", "tx", "signals"], opts)
        return light, full

    def drone_kernel(self, signals: bool = False) -> ca.Function:
        """The per-drone SX kernel that :meth:`couple` maps over the drones.

        ``(x, s_to, s_domega, leader, p, t) -> (xdot, tx)``, or with ``signals``
        ``(x, s_to, s_domega, leader, p, t, consistency) -> (xdot, tx, signals)``: ``x`` one
        drone's state (30 for SIDO), ``s_to = [s_theta; s_omega]`` and ``s_domega`` its
        neighbour sums, ``leader = [theta0; dtheta0; ddtheta0]``, ``p`` its entries of the
        rows :attr:`param_rows` of :attr:`param_matrix`, ``tx`` the acceleration it transmits,
        ``signals`` its block of :data:`SIGNAL_BLOCK`.
        """
        return self._kernels[1 if signals else 0]

    def couple(self, kernel: ca.Function, X, t, extra=(), blocks: bool = False) -> list:
        """Evaluate a per-drone kernel over the formation, coupled through the graph.

        Parameters
        ----------
        kernel : casadi.Function
            ``(x_i, s_to_i, s_domega_i, leader, p_i, t, *extra_i) -> (out_0, tx, out_2, ...)``,
            :meth:`drone_kernel` or a function built around it; output 1 must be the
            transmitted acceleration ``tx`` (3 rows).
        X : casadi.MX, shape (state block size, N), or LevelBlocks
            The drones' states, one column per drone; the neighbour sums are formed from them.
        t : casadi.MX
            Time (s).
        extra : sequence of casadi.MX or LevelBlocks
            Further per-drone inputs, one column per drone.
        blocks : bool
            Return each output as :class:`LevelBlocks` (one matrix per level, as the kernel
            produced it) instead of one matrix in drone order. A chain of ``couple`` calls
            (the stages of an integrator) passes blocks along and gathers once at the end,
            saving a copy of the whole state per call.

        Returns
        -------
        list
            Each output of ``kernel`` (one column per drone, drone order; or LevelBlocks),
            and last the residual of the neighbour-acceleration loop (``0`` unless the graph
            has cycles).

        The neighbour accelerations ``s_domega`` of the same instant are exact: on acyclic
        graphs the drones are evaluated level by level (each level fed the ``tx`` of the levels
        below it, Gauss-Seidel in topological order, no iteration); with cycles by the Jacobi
        sweeps of the module docstring.
        """
        if self.faults is not None:
            raise ParameterError("couple: this formation has faults; its coupling is fault_couple (time-varying "
                                 "weights, noise, delay), which symform.simulate uses")
        plan = self._plan
        Xb = self.to_blocks(X)
        extra_b = [self.to_blocks(e) for e in extra]
        rows = lambda name: self.law.state.slice(name)  # noqa: E731 - index arithmetic via the Block
        th, om = rows("theta"), rows("omega")
        if om.start == th.stop:                              # theta and omega adjacent: one slice
            TO = ca.horzcat(*[B[th.start:om.stop, :] for B in Xb])
        else:                                                # pragma: no cover - layout keeps them adjacent
            TO = ca.horzcat(*[ca.vertcat(B[th, :], B[om, :]) for B in Xb])
        S = dense_times_sparse(TO, plan.A.T)                # [s_theta; s_omega], 6 x N, level order
        th0, dth0, ddth0 = self.leader.function()(t)
        lead = ca.vertcat(th0, dth0, ddth0)
        kern, hoist = self._hoisted(kernel)
        shared = [] if hoist is None else [hoist(lead, t)]

        def mapped(k, s_do):
            # a plain serial map (leader and t repeated by the call): a map with ``reduce_in``
            # is wrapped in a function that copies every output once more
            a, b = plan.offsets[k], plan.offsets[k + 1]
            f = kern if b - a == 1 else kern.map(b - a)
            Sk = S if plan.nlevels == 1 else S[:, a:b]
            return f(Xb[k], Sk, s_do, lead, ca.DM(plan.P[:, a:b]), t, *shared, *[e[k] for e in extra_b])

        if self.loop_method == "jacobi":
            X0 = Xb[0]
            q, g = self.law.u_affine.map(self.n)(X0, ca.vertcat(S, ca.MX.zeros(3, self.n)),
                                                 ca.repmat(lead, 1, self.n), ca.DM(self.param_matrix))
            s_do, residual = self._jacobi(q, g, X0, X0[self.law.state.slice("omega"), :], t,
                                          sparse_constant(self.topology.adjacency.T))
            parts = [list(mapped(0, s_do))]
        else:
            residual = ca.MX(0)
            parts, txs = [], []
            for k in range(plan.nlevels):
                m = plan.offsets[k + 1] - plan.offsets[k]
                s_domega = ca.MX(ca.DM.zeros(3, m))
                for j, sub in plan.blocks[k]:
                    s_domega = dense_times_sparse(txs[j], sub.T, s_domega)
                outs = mapped(k, s_domega)
                parts.append(outs)
                txs.append(outs[1])
        out = [LevelBlocks(o[i] for o in parts) for i in range(kernel.n_out())]
        if not blocks:
            out = [self.from_blocks(o) for o in out]
        return out + [residual]

    def _hoisted(self, kernel: ca.Function):
        """``kernel`` with its subexpressions of the leader and time alone hoisted out.

        Returns ``(kernel', H)``: ``kernel'`` takes one more input after ``t`` (the hoisted
        values) and ``H(leader, t)`` computes them once per evaluation of the formation - e.g.
        the ``1.5 sin(0.5 t)`` of the paper's disturbance, otherwise evaluated per drone.
        ``H`` is ``None`` when nothing depends on the shared inputs alone.
        """
        cache = self.__dict__.setdefault("_hoist_cache", {})
        if id(kernel) in cache:
            return cache[id(kernel)][1:]
        ins = kernel.sx_in()
        outs = kernel.call(ins)
        flat = ca.vertcat(*[ca.vec(o) for o in outs])
        ret, syms, par = ca.extract_parametric(flat, ca.vertcat(ins[3], ins[5]))
        if not syms:
            cache[id(kernel)] = (kernel, kernel, None)
            return kernel, None
        h = ca.vertcat(*syms)
        parts, k = [], 0
        for o in outs:
            parts.append(ca.reshape(ret[k:k + o.numel()], o.shape[0], o.shape[1]))
            k += o.numel()
        names_in = [kernel.name_in(i) for i in range(kernel.n_in())]
        new_ins = ins[:6] + [h] + ins[6:]
        kern = ca.Function(kernel.name() + "_h", new_ins, parts, names_in[:6] + ["hoisted"] + names_in[6:],
                           [kernel.name_out(i) for i in range(kernel.n_out())], {"cse": True})
        hoist = ca.Function(kernel.name() + "_shared", [ins[3], ins[5]], [ca.vertcat(*par)], ["leader", "t"], ["hoisted"])
        cache[id(kernel)] = (kernel, kern, hoist)
        return kern, hoist

    def to_blocks(self, M) -> "LevelBlocks":
        """A matrix with one column per drone (drone order) as :class:`LevelBlocks`."""
        if isinstance(M, LevelBlocks):
            return M
        plan = self._plan
        if plan.nlevels == 1 and plan.identity:
            return LevelBlocks([M])
        out = []
        for idx in plan.levels:
            cols = columns(idx, self.n)
            out.append(M if cols is None else M[:, cols])
        return LevelBlocks(out)

    def from_blocks(self, B: "LevelBlocks"):
        """:class:`LevelBlocks` back to one matrix, one column per drone in drone order."""
        M = B[0] if len(B) == 1 else ca.horzcat(*B)
        return M if self._plan.identity else M[:, self._plan.inverse]

    def _build_rhs(self, signals: bool = True) -> ca.Function:
        """The formation's right-hand side: :meth:`drone_kernel` coupled by :meth:`couple`.

        With ``signals`` the function is ``(x, t) -> (xdot, signals)``, else ``(x, t) -> xdot``
        (what the inner RK stages need). With faults it is the continuous-time view, coupled by
        :meth:`fault_couple`: the graph, weights and effectiveness in force at ``t`` (selected by
        time), no noise and no delay (they live in the fixed step of :mod:`symform.simulate`), an
        isolated drone holding its current attitude; the simulation does not use it, it serves
        checks and plots.
        """
        lay, n = self.layout, self.n
        x = ca.MX.sym("x", lay.size)
        t = ca.MX.sym("t")
        X = ca.reshape(x, lay.block.size, n)
        theta = X[self.law.state.slice("theta"), :]
        if self.faults is None:
            name = "formation"
            couple = lambda kernel, extra: self.couple(kernel, X, t, extra)   # noqa: E731
            consistency = lambda: self.consistency(theta)                   # noqa: E731
        else:
            from .faults import step_values_at_time

            name, sv = "formation_fault", step_values_at_time(self.faults, t)
            couple = lambda kernel, extra: self.fault_couple(kernel, X, t, sv, extra=extra)  # noqa: E731
            consistency = lambda: self.consistency(theta, sv["w_int"])                # noqa: E731
        if not signals:
            xdot = couple(self.drone_kernel(False), ())[0]
            return ca.Function(name + "_xdot", [x, t], [ca.reshape(xdot, -1, 1)], ["x", "t"], ["xdot"])
        xdot, _, sig, residual = couple(self.drone_kernel(True), [consistency()])
        th0, dth0, _ = self.leader.function()(t)
        sig = ca.vertcat(ca.reshape(sig, -1, 1), th0, dth0, residual)
        return ca.Function(name + "_rhs", [x, t], [ca.reshape(xdot, -1, 1), sig], ["x", "t"], ["xdot", "signals"])

    def _jacobi(self, q, g, X, omega_m, t, WT, eff=None):
        """Graphs with cycles: Jacobi sweeps on ``U = q + g s_domega(U)`` (module docstring).

        ``q``, ``g`` the law's affine form at the measured state, ``X`` the true states, ``omega_m``
        the measured rates, ``WT`` the transposed weights, ``eff`` (3 x N) the actuator
        effectiveness the plant applies (faults). Returns ``(s_domega, residual)``.
        """
        n, st = self.n, self.law.state
        pr = lambda name: self.param_matrix[self.law.params.slice(name), :]  # noqa: E731
        J = pr("inertia")
        theta, omega = X[st.slice("theta"), :], X[st.slice("omega"), :]
        if OmegaDot(self.config.omega_dot).true_disturbance:      # what the neighbour's plant does
            d = self.disturbance.function().map(n)(theta, omega, ca.repmat(t, 1, n))
            base = _coriolis_matrix(omega, J) + d
            G = ca.DM(1.0 / J) if eff is None else ca.DM(1.0 / J) * eff
        else:                                                       # what it computes
            d_hat = X[st.slice("d_hat"), :] if "d_hat" in st else ca.MX.zeros(3, n)   # the law's estimate
            base = _coriolis_matrix(omega_m, J) + d_hat
            G = ca.DM(1.0 / J)
        s_domega, residual = jacobi_sweeps(q, g, base, G, ca.DM(pr("u_lower")), ca.DM(pr("u_upper")), WT, self.sweeps)
        return ca.densify(s_domega), residual


    # ------------------------------------------------------------------ faults
    def _init_faults(self) -> None:
        """The fault-time pieces: signal layout, kernels, the loop plan on the union graph."""
        from . import faults as fl

        n, sch = self.n, self.faults
        self.signal_layout = FormationLayout(FAULT_SIGNAL_BLOCK, n, SHARED_SIGNALS)
        P = self.param_matrix
        varying = np.nonzero(np.any(P != P[:, :1], axis=1))[0]
        pr = self.law.params
        fixed = set(range(pr.slice("deg").start, pr.slice("deg").stop)) | set(range(pr.slice("b").start,
                                                                                    pr.slice("b").stop))
        self.param_rows = varying
        self.fault_param_rows = np.array([r for r in varying if r not in fixed], dtype=int)
        self._kernels = (fl.fault_kernel(self, False), fl.fault_kernel(self, True))
        # how the same-instant loop is solved without a delay (the continuous view uses it with one)
        if not OmegaDot(self.config.omega_dot).couples or not np.any(sch.union):
            self._coupling, self.sweeps, self.contraction = "none", 0, 0.0
        elif sch.union_is_acyclic:
            self._fault_levels = levels_of(sch.union)
            self._coupling, self.sweeps, self.contraction = "levels", len(self._fault_levels) - 1, 0.0
        else:
            self._coupling = "jacobi"
            self.sweeps, self.contraction = jacobi_plan(
                self.law, [(self._mode_params(m), m.adjacency, m.effectiveness) for m in sch.modes],
                self.config.omega_dot, "on the fault schedule's graphs")
        self.loop_method = "delayed" if (sch.delay is not None and self._coupling != "none") else self._coupling
        if self.loop_method == "delayed":
            self.sweeps = 0

    def _mode_params(self, mode) -> np.ndarray:
        """:attr:`param_matrix` with a mode's ``deg`` and ``b`` (``b := 1`` for isolated drones)."""
        P = self.param_matrix.copy()
        pr = self.law.params
        b = mode.pinning.copy()
        b[list(mode.isolated)] = 1.0
        P[pr.slice("deg"), :] = mode.in_degree
        P[pr.slice("b"), :] = b
        return P

    def fault_couple(self, kernel: ca.Function, X, t, sv: dict, noise=None, hold=None, delayed=None,
                     extra=()) -> list:
        """:meth:`couple` for a formation with faults: one formation-wide evaluation of ``kernel``.

        Parameters
        ----------
        kernel : casadi.Function
            ``(x_i, s_to_i, s_domega_i, leader, p_i, t, dyn_i, *extra_i) -> (out_0, tx, ...)``
            (:func:`symform.faults.fault_kernel` or a stage kernel built around it).
        X : casadi.MX, shape (state block size, N)
            True states, drone order.
        t : casadi.MX
            Time of this evaluation (s).
        sv : dict
            The step's fault quantities (:func:`symform.faults.step_values`).
        noise : casadi.MX (6, N), optional
            This step's measurement noise ``[attitude; rates]`` per drone.
        hold : casadi.MX (3, N), optional
            The held attitudes (used by isolated drones); default: the measured attitudes.
        delayed : casadi.MX (9, N), optional
            With a delay fault: every drone's ``[Theta_m; Omega_m; tx]`` of ``d`` steps ago.
        extra : sequence of casadi.MX (., N)
            Further per-drone inputs after ``dyn``.

        Returns
        -------
        list
            Each output of ``kernel`` (one column per drone, drone order), then the residual of
            the neighbour-acceleration loop (0 unless the union graph has cycles).

        Neighbour sums use the weights in force, ``S = [Theta_m; Omega_m] A(t)^T``, from the
        measured (noisy) states of this stage, or the delayed data; ``s_domega`` comes from the
        delayed accelerations, the level-by-level solve on the union graph, or Jacobi sweeps.
        """
        from .faults import weight_matrix

        law, n, sch = self.law, self.n, self.faults
        st = law.state
        theta, omega = X[st.slice("theta"), :], X[st.slice("omega"), :]
        Z = noise if noise is not None else ca.MX(ca.DM.zeros(6, n))
        theta_m, omega_m = theta + Z[:3, :], omega + Z[3:, :]
        hold = theta_m if hold is None else hold
        WT = weight_matrix(sch.union, sv["w"]).T                 # WT[j, i] = a_ij(t)
        src = ca.vertcat(theta_m, omega_m) if delayed is None else delayed[:6, :]
        S = ca.densify(ca.mtimes(src, WT))                       # [s_theta; s_omega], 6 x N
        th0, dth0, ddth0 = self.leader.function()(t)
        lead = ca.vertcat(th0, dth0, ddth0)
        dyn = ca.vertcat(sv["deg"], sv["b"], sv["iso"], hold, Z, sv["eff"])
        P = ca.DM(self.param_matrix[self.fault_param_rows, :])

        def call(idx, s_do):
            f = kernel if len(idx) == 1 else kernel.map(len(idx))
            cols = None if len(idx) == n else (idx.tolist() if len(idx) > 1 else int(idx[0]))
            pick = (lambda M: M) if cols is None else (lambda M: M[:, cols])  # noqa: E731
            return f(pick(X), pick(S), s_do, lead, pick(P), t, pick(dyn),
                     *[pick(e) for e in extra])

        every = np.arange(n)
        if delayed is not None or self._coupling == "none":
            s_do = (ca.densify(ca.mtimes(delayed[6:9, :], WT)) if delayed is not None and self._coupling != "none"
                    else ca.MX(ca.DM.zeros(3, n)))
            return list(call(every, s_do)) + [ca.MX(0)]
        if self._coupling == "jacobi":
            s_do, residual = self._fault_jacobi(X, S, t, sv, Z, hold, WT, lead)
            return list(call(every, s_do)) + [residual]
        W = weight_matrix(sch.union, sv["w"])
        tx = [ca.MX(ca.DM.zeros(3, 1)) for _ in range(n)]
        per_level = []
        for idx in self._fault_levels:
            TX = ca.horzcat(*tx)
            s_do = ca.densify(ca.mtimes(TX, W[idx.tolist(), :].T))
            outs = call(idx, s_do)
            per_level.append((idx, outs))
            for c, i in enumerate(idx):
                tx[int(i)] = outs[1][:, c]
        order = np.concatenate([idx for idx, _ in per_level])
        inverse = np.argsort(order).tolist()
        identity = bool(np.array_equal(order, every))
        result = []
        for k in range(kernel.n_out()):
            M = ca.horzcat(*[outs[k] for _, outs in per_level])
            result.append(M if identity else M[:, inverse])
        return result + [ca.MX(0)]

    def _fault_jacobi(self, X, S, t, sv, Z, hold, WT, lead):
        """Jacobi sweeps on ``U = q + g s_domega(U)`` with the step's weights, hold and effectiveness."""
        law, n = self.law, self.n
        st, pr = law.state, law.params
        parts = []
        for f in st:
            blk = X[st.slice(f.name), :]
            if f.name == "theta":
                blk = blk + Z[:3, :]
            elif f.name == "omega":
                blk = blk + Z[3:, :]
            parts.append(blk)
        Xm = ca.vertcat(*parts)
        iso = sv["iso"]
        P = ca.MX(ca.DM(self.param_matrix))
        P[pr.slice("deg"), :] = sv["deg"]
        P[pr.slice("b"), :] = ca.if_else(iso, ca.DM.ones(1, n), sv["b"])
        leadn = ca.repmat(lead, 1, n)
        lead_eff = ca.if_else(ca.repmat(iso, 9, 1), ca.vertcat(hold, ca.MX.zeros(6, n)), leadn)
        q, g = law.u_affine.map(n)(Xm, ca.vertcat(S, ca.MX.zeros(3, n)), lead_eff, P)
        return self._jacobi(q, g, X, Xm[st.slice("omega"), :], t, WT, sv["eff"])

    def start_signals(self, x0) -> np.ndarray:
        """The signals at ``t = 0`` as the first simulation step computes them (faults included).

        Step 0's noise, the first mode's weights, the delay line at its initial fill, the hold at
        the measured attitude. Without faults: :attr:`rhs` at ``t = 0``.
        """
        if self.faults is None:
            return np.array(self.rhs(x0, 0.0)[1]).ravel()
        from .faults import start_values, step_noise

        lay, n = self.layout, self.n
        x = ca.MX.sym("x", lay.size)
        X = ca.reshape(x, lay.block.size, n)
        t = ca.MX(0.0)
        sv = start_values(self.faults)
        Z = step_noise(self.faults, ca.MX(0.0), n)
        st = self.law.state
        theta, omega = X[st.slice("theta"), :], X[st.slice("omega"), :]
        delayed = None
        if self.faults.delay is not None:
            delayed = ca.vertcat(theta, omega, ca.MX.zeros(3, n))
        outs = self.fault_couple(self.drone_kernel(True), X, t, sv, Z, None, delayed,
                                 extra=[self.consistency(theta, sv["w_int"])])
        th0, dth0, _ = self.leader.function()(t)
        sig = ca.vertcat(ca.reshape(outs[2], -1, 1), th0, dth0, outs[-1])
        return np.array(ca.Function("start_signals", [x], [sig])(x0)).ravel()


    def consistency(self, theta, w_int=None):
        """``sqrt(sum_j a_ij |Theta_i - Theta_j|^2)`` per drone, edge by edge (no cancellation).

        ``theta``: CasADi MX, shape (3, N), true attitudes, one column per drone; returns shape
        (1, N), dense. With faults the weights are ``w_int``, those of the *intended* graph in
        force (switches, no link losses: a lost link does not remove the disagreement across it
        from the metric), on the nonzeros of the schedule's ``union_intended``.
        """
        if self.faults is not None:
            r, c = nonzeros(self.faults.union_intended)
            return edge_consistency(theta, r, c, self.n, w_int)
        A = self.topology.adjacency
        ii, jj = np.nonzero(A)
        return edge_consistency(theta, ii, jj, self.n, A[ii, jj])

    # ------------------------------------------------------------------
    def initial_state(self, theta, omega, t0: float = 0.0) -> np.ndarray:
        """The flat initial state from attitudes and rates (each shape (N, 3)).

        Auxiliary states start at 0; observer states follow :attr:`LawConfig.observer_init`.
        """
        p = ProblemList("initial state")
        arrays = {}
        for name, v in (("theta", theta), ("omega", omega)):
            arr, why = real_array(v)
            if arr is None:
                p.add(name, f"a number, 3 numbers or ({self.n}, 3) real numbers, {why}", v)
                continue
            try:
                arr = np.broadcast_to(arr, (self.n, 3))
            except ValueError:
                p.add(name, f"a number, 3 numbers or an array of shape ({self.n}, 3)", Text(f"shape {arr.shape}"))
                continue
            if not np.all(np.isfinite(arr)):
                bad = [f"drone {i + 1} {AXES[k]}" for i, k in zip(*np.nonzero(~np.isfinite(arr)))]
                p.add(name, "finite numbers", Text("non-finite at " + ", ".join(bad[:10])))
            arrays[name] = arr
        p.raise_if_any(ParameterError)
        theta, omega = arrays["theta"], arrays["omega"]
        x0 = self.layout.pack({"theta": theta, "omega": omega})
        if self.config.observer and self.config.observer_init == "consistent":
            sig = np.array(self.rhs(x0, t0)[1]).ravel() if self.faults is None else self.start_signals(x0)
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


def _per_drone(name, value, n, cls, problems: ProblemList):
    """One ``cls`` for every drone, or one each; problems are gathered, not raised."""
    if isinstance(value, cls):
        return (value,) * n
    try:
        value = tuple(value)
    except TypeError:
        problems.add(name, f"a {cls.__name__} or a sequence of them", Text(type(value).__name__))
        return ()
    if len(value) == 1:
        value = value * n
    if len(value) != n:
        problems.add(name, f"one {cls.__name__} or {n} (one per drone)", Text(f"{len(value)}"))
    for i, v in enumerate(value):
        if not isinstance(v, cls):
            problems.add(f"{name}[{i + 1}]", f"a {cls.__name__}", Text(type(v).__name__))
    return value


def _schedule(faults, topology):
    """``faults`` as a :class:`~symform.faults.FaultSchedule`, or ``None`` when there are none."""
    from .faults import FaultSchedule

    if faults is None:
        return None
    if isinstance(faults, FaultSchedule):
        if faults.topology != topology:
            raise ParameterError("faults: expected a FaultSchedule built on this formation's topology, "
                                 "received one built on another graph")
        return faults if faults.faults else None
    if isinstance(faults, (str, bytes, dict)) or not hasattr(faults, "__iter__"):
        raise ParameterError(f"faults: expected a sequence of faults (symform.faults), received "
                             f"{type(faults).__name__}")
    faults = tuple(faults)
    return FaultSchedule(faults, topology) if faults else None
