"""The per-drone kernel of a formation with faults, and the signals it adds."""
from __future__ import annotations

import casadi as ca

from ..layout import Block
from ..options import OmegaDot

__all__ = ["DYN_BLOCK", "FAULT_SIGNALS", "fault_kernel"]


#: The per-drone, per-step fault inputs of :func:`fault_kernel`.
DYN_BLOCK = Block([
    ("deg", 1, "sum_j a_ij(t): in-degree under the graph in force", ""),
    ("b", 1, "b_i0(t): pinning under the graph in force", ""),
    ("iso", 1, "1 when the drone receives from nobody and is unpinned (attitude hold), else 0", ""),
    ("hold", 3, "attitude held while isolated (the virtual leader of the hold)", "rad"),
    ("noise_theta", 3, "attitude measurement noise of this step", "rad"),
    ("noise_omega", 3, "rate measurement noise of this step", "rad/s"),
    ("eff", 3, "actuator effectiveness per axis", ""),
])

#: Signals a formation with faults adds to :data:`symform.closedloop.SIGNAL_BLOCK`.
FAULT_SIGNALS = (
    ("u_applied", 3, "torque the plant applies: effectiveness * sat(U_i)", "N m"),
    ("theta_meas", 3, "attitude the controller measured (Theta_i + noise)", "rad"),
    ("omega_meas", 3, "rates the controller measured (Omega_i + noise)", "rad/s"),
    ("s_theta", 3, "sum_j a_ij(t) Theta_j as received (delayed, noisy)", "rad"),
    ("s_omega", 3, "sum_j a_ij(t) Omega_j as received (delayed, noisy)", "rad/s"),
    ("isolated", 1, "1 while the drone holds its attitude (receives from nobody, unpinned)", ""),
)


def fault_kernel(formation, signals: bool) -> ca.Function:
    """The per-drone kernel of a formation with faults.

    ``(x, s_to, s_domega, leader, p, t, dyn[, consistency]) -> (xdot, tx[, signals])``, like
    :meth:`symform.closedloop.Formation.drone_kernel` with ``dyn`` (:data:`DYN_BLOCK`) added.
    The law (:class:`symform.law.DroneLaw`, unchanged) receives what the faults make of its
    inputs: the measured state (``x`` with noise on ``theta`` and ``omega``), the weights in
    force (``deg``, ``b``), and for an isolated drone the hold (``b := 1``, ``Theta_0 := hold``,
    ``Theta_0' = Theta_0'' = 0``). The plant rows of ``xdot`` are replaced by the true
    dynamics with the torque the plant applies: ``Theta' = Omega``,
    ``Omega' = F(Omega) + G (eff * sat(U)) + D(Theta, Omega, t)`` (:func:`symform.model.angular_acceleration`,
    true state). ``tx`` is what the drone transmits as its acceleration: the true ``Omega'``
    (``exact``), ``F(Omega_m) + G sat(U) + D^`` (``estimated``, what it can compute) or 0.
    """
    from .. import model

    law, st = formation.law, formation.law.state
    P = formation.param_matrix
    rows = formation.fault_param_rows
    xs = ca.SX.sym("x", st.size)
    s_to = ca.SX.sym("s_to", 6)
    s_do = ca.SX.sym("s_domega", 3)
    ld = ca.SX.sym("leader", law.LEADER.size)
    pv = ca.SX.sym("p", len(rows))
    t = ca.SX.sym("t")
    dyn = ca.SX.sym("dyn", DYN_BLOCK.size)
    D = DYN_BLOCK.split(dyn)
    iso = D["iso"]
    p = ca.SX(ca.DM(P[:, 0]))
    for k, r in enumerate(rows):
        p[int(r)] = pv[k]
    p[law.params.slice("deg")] = D["deg"]
    p[law.params.slice("b")] = ca.if_else(iso, 1.0, D["b"])
    theta, omega = xs[st.slice("theta")], xs[st.slice("omega")]
    parts = st.split(xs)
    parts["theta"] = theta + D["noise_theta"]
    parts["omega"] = omega + D["noise_omega"]
    xm = ca.vertcat(*[parts[f.name] for f in st])
    hold_leader = ca.vertcat(D["hold"], ca.SX.zeros(6))
    lead = ca.if_else(iso, hold_leader, ld)
    d_true = formation.disturbance.function()(theta, omega, t)
    names = ["xdot", "f", "g"] + [f.name for f in law.signals]
    e = dict(zip(names, law.function(names)(xm, ca.vertcat(s_to, s_do), lead, p, d_true)))
    u_app = D["eff"] * e["u_sat"]
    J = p[law.params.slice("inertia")]
    accel = model.angular_acceleration(omega, u_app, d_true, J)      # the plant: true state, applied torque
    xparts = st.split(e["xdot"])
    xparts["theta"], xparts["omega"] = omega, accel
    xdot = ca.vertcat(*[xparts[f.name] for f in st])
    tx = OmegaDot(formation.config.omega_dot).transmitted(accel, e["f"], e["g"], e["u_sat"], e["d_hat"])
    e["track_err"] = theta - ld[law.LEADER.slice("theta0")]
    e["consistency"] = ca.SX.sym("consistency")
    e.update(u_applied=u_app, theta_meas=parts["theta"], omega_meas=parts["omega"],
             s_theta=s_to[:3], s_omega=s_to[3:], isolated=iso)
    ins = [xs, s_to, s_do, ld, pv, t, dyn]
    names_in = ["x", "s_to", "s_domega", "leader", "p", "t", "dyn"]
    opts = {"cse": True}
    if not signals:
        return ca.Function("drone_fault_xdot", ins, [xdot, tx], names_in, ["xdot", "tx"], opts)
    block = formation.signal_layout.block
    sig = ca.vertcat(*[e[f.name] for f in block])
    return ca.Function("drone_fault_full", ins + [e["consistency"]], [xdot, tx, sig],
                       names_in + ["consistency"], ["xdot", "tx", "signals"], opts)
