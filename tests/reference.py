"""An independent NumPy implementation of the paper's equations, for tests only.

Written from the paper's text, not from symform's code: every formula is typed again here,
Omega_id' is differentiated **by hand** (symform uses automatic differentiation), and the
neighbour-acceleration coupling is solved drone by drone in topological order (symform uses
Jacobi sweeps on matrices). Agreement between the two is the evidence that symform's single
symbolic model is the paper's.
"""
from __future__ import annotations

import numpy as np

PAPER = dict(J=np.array([6.23e-3, 6.23e-3, 1.12e-3]), lo=np.array([-0.04, -0.04, -0.008]),
             hi=np.array([0.04, 0.04, 0.008]), k_theta=500.0, k_omega=500.0, p_theta=3.0, p_omega=1.0,
             h1=0.01, h2=0.001, rho=(0.001, 0.01, 0.1))


def leader(t):
    """Theta_0 = 0.2 sin(0.5 t) per axis, and its derivatives by hand."""
    return (np.full(3, 0.2 * np.sin(0.5 * t)), np.full(3, 0.1 * np.cos(0.5 * t)),
            np.full(3, -0.05 * np.sin(0.5 * t)))


def disturbance(theta, t):
    """D_i = 0.3 sin(theta_k t) + 1.5 sin(0.5 t) per axis."""
    return 0.3 * np.sin(theta * t) + 1.5 * np.sin(0.5 * t)


def F(omega, J):
    p, q, r = omega
    Jx, Jy, Jz = J
    return np.array([(Jy - Jz) * q * r / Jx, (Jz - Jx) * p * r / Jy, (Jx - Jy) * p * q / Jz])


def sig(x, a):
    return np.abs(x) ** a * np.sign(x)


def drone(st, s_theta, s_omega, s_domega, lead, deg, b, P, D, *, observer=True, antisat=True,
          obs_input="commanded"):
    """One drone: returns dict with u, u_sat, accel, e_theta, e_omega, omega_id, omega_id_dot, xdot parts."""
    th0, dth0, ddth0 = lead
    J, lo, hi = P["J"], P["lo"], P["hi"]
    c = deg + b
    th, om = st["theta"], st["omega"]
    z3 = np.zeros(3)
    xt = st["xi_theta"] if antisat else z3
    xo = st["xi_omega"] if antisat else z3
    dh = st["d_hat"] if observer else z3
    G = 1.0 / J
    f = F(om, J)
    e_th = deg * th - s_theta + b * (th - th0) - xt
    om_id = (-P["k_theta"] * e_th + s_omega + b * dth0 - P["p_theta"] * xt) / c
    xt_dot = -P["p_theta"] * xt + c * xo if antisat else z3
    e_th_dot = c * om - s_omega - b * dth0 - xt_dot          # by hand: d/dt of e_th
    om_id_dot = (-P["k_theta"] * e_th_dot + s_domega + b * ddth0 - P["p_theta"] * xt_dot) / c
    e_om = om - om_id - xo
    u = -J * (P["k_omega"] * e_om + f + dh - om_id_dot + P["p_omega"] * xo + c * (e_th - xt))
    us = np.clip(u, lo, hi)
    accel = f + G * us + D
    out = dict(u=u, u_sat=us, accel=accel, e_theta=e_th, e_omega=e_om, omega_id=om_id,
               omega_id_dot=om_id_dot, theta=om, omega=accel)
    if antisat:
        out["xi_theta"] = xt_dot
        out["xi_omega"] = -P["p_omega"] * xo - c * xt + G * (us - u)
    if observer:
        uo = us if (obs_input == "applied" and not antisat) else u
        out["z_omega"] = f + G * uo + dh - om_id_dot + P["p_omega"] * xo + c * xt
        mu0 = st["z_omega"] - e_om
        z = [st[f"sigma{k}"] for k in range(3)]
        g0, g1, g2 = P["rho"][2], P["rho"][1], P["rho"][0]       # Levant numbering
        v0 = -g0 * sig(z[0] - mu0, 2 / 3) + z[1]
        v1 = -g1 * sig(z[1] - v0, 1 / 2) + z[2]
        out["sigma0"], out["sigma1"], out["sigma2"] = v0, v1, -g2 * np.sign(z[2] - v1)
        lam0 = z[1]
        mu1 = mu0 + lam0
        out["d_hat"] = -P["h1"] * sig(mu1, 0.5) - P["h2"] * st["eta"] - lam0
        out["eta"] = np.sign(mu1)
        out["mu0"], out["lambda0"] = mu0, lam0
    return out


def formation(states, t, A, b, P, *, observer=True, antisat=True, mode="exact", obs_input="commanded"):
    """All drones, the coupling solved in topological order (acyclic graphs only)."""
    n = len(states)
    lead = leader(t)
    deg = A.sum(axis=1)
    D = [disturbance(s["theta"], t) for s in states]
    s_theta = [sum(A[i, j] * states[j]["theta"] for j in range(n)) for i in range(n)]
    s_omega = [sum(A[i, j] * states[j]["omega"] for j in range(n)) for i in range(n)]
    # topological order by repeated scanning
    done, order = set(), []
    while len(order) < n:
        progressed = False
        for i in range(n):
            if i not in done and all(j in done for j in range(n) if A[i, j] > 0):
                done.add(i)
                order.append(i)
                progressed = True
        if not progressed:
            raise ValueError("reference formation handles acyclic graphs only")
    out = [None] * n
    tx = [None] * n
    for i in order:
        if mode == "none":
            sd = np.zeros(3)
        else:
            sd = sum(A[i, j] * tx[j] for j in range(n) if A[i, j] > 0) if np.any(A[i] > 0) else np.zeros(3)
        out[i] = drone(states[i], s_theta[i], s_omega[i], sd, lead, deg[i], b[i], P, D[i],
                       observer=observer, antisat=antisat, obs_input=obs_input)
        if mode == "exact":
            tx[i] = out[i]["accel"]
        else:
            dh = states[i]["d_hat"] if observer else np.zeros(3)
            tx[i] = F(states[i]["omega"], P["J"]) + out[i]["u_sat"] / P["J"] + dh
    for i in range(n):
        out[i]["d"] = D[i]
        out[i]["track_err"] = states[i]["theta"] - lead[0]
        out[i]["consistency"] = np.sqrt(sum(A[i, j] * np.sum((states[i]["theta"] - states[j]["theta"]) ** 2)
                                            for j in range(n)))
    return out
