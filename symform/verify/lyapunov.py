"""The Lyapunov argument, done from the closed loop.

1. :func:`derive` — along the closed loop of the one law, in the coordinates
   ``z = (E~_theta, xi_theta, E~_omega, xi_omega)`` (``xi`` only with the auxiliary system)
   and ``w = (D~, Delta U)`` (plus ``sum_j a_ij D~_j`` in the ``estimated`` mode), the error
   dynamics are affine: ``z' = A z + B w``. ``A`` and ``B`` are *computed* (Jacobians after an
   exact change of variables), and the identity ``z' - A z - B w = 0`` is proved in SymPy.
   Then ``V' = z^T Q z + z^T B w`` with ``Q = (A + A^T)/2``: the off-diagonal entries of ``Q``
   are the cross terms that do not cancel; entries of ``A`` whose symmetric part vanishes are
   the couplings that do cancel.
2. :func:`conditions` — with Young's inequality ``(B^T z)_m w_m <= (k_m/2)(B^T z)_m^2 +
   w_m^2/(2 k_m)`` (the paper's weights: 1/2 on both sides), ``V' <= -alpha V + gamma``
   holds when ``M(alpha) = -(Q + alpha/2 I + 1/2 B K B^T)`` is positive semidefinite; the
   gain conditions are the LDL pivots of ``M(0)``, derived symbolically.
3. :func:`certify` — for given gains and graph: the largest ``alpha`` (``2 lambda_min``),
   a rational ``alpha`` just below it, and an exact certificate per drone: ``M = L D L^T`` with
   ``D >= 0`` in rationals, so that, identically,

       V_i' + alpha V_i - sum_m w_m^2/(2 k_m) + sum_j D_jj (l_j^T z)^2
             + sum_m (k_m (B^T z)_m - w_m)^2 / (2 k_m)  ==  0,

   which :meth:`Certificate.verify` re-checks by exact expansion. With ``|D~_i| <= D~bar_i``
   and ``||Delta U_i|| <= Delta U-bar_i`` it gives ``V' <= -alpha V + gamma``,
   ``gamma = sum_i (D~bar_i^2 + ||G_i||^2 Delta U-bar_i^2) / 2``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction

import casadi as ca
import numpy as np
import sympy as sp

from ..bridge import function_to_sympy
from ..law import LawConfig
from ..layout import AXES
from .claims import _simplify, sympy_name
from .setting import DroneSetting

__all__ = ["Derivation", "derive", "conditions", "Certificate", "certify", "vdot_along"]


@dataclass
class Derivation:
    """``z' = A z + B w`` for one follower, in SymPy (see module docstring)."""

    cfg: LawConfig
    z_labels: list
    w_labels: list
    A: sp.Matrix
    B: sp.Matrix
    identity_holds: bool
    free_of_state: bool
    vdot: sp.Expr                    # V_i' in (z, w) and the parameters, exact
    z: list
    w: list
    params: dict                     # label -> sympy symbol of the parameters
    setting: DroneSetting = field(repr=False)

    @property
    def Q(self) -> sp.Matrix:
        return (self.A + self.A.T) / 2

    def cross_terms(self) -> list[dict]:
        """Terms of ``V'`` that couple different variables: the ones that remain and the ones that cancel."""
        out = []
        Q, A = self.Q, self.A
        n = len(self.z)
        for i in range(n):
            for j in range(i + 1, n):
                q = sp.factor(sp.simplify(2 * Q[i, j]))
                if q != 0:
                    out.append({"terms": f"{self.z_labels[i]} * {self.z_labels[j]}", "coefficient": sp.sstr(self._c(q)),
                                "cancels": False})
                elif A[i, j] != 0 or A[j, i] != 0:
                    out.append({"terms": f"{self.z_labels[i]} * {self.z_labels[j]}",
                                "coefficient": f"{sp.sstr(self._c(A[j, i]))} + ({sp.sstr(self._c(A[i, j]))})",
                                "cancels": True})
        for i in range(n):
            for m in range(len(self.w)):
                b = sp.factor(self.B[i, m])
                if b != 0:
                    out.append({"terms": f"{self.z_labels[i]} * {self.w_labels[m]}", "coefficient": sp.sstr(self._c(b)),
                                "cancels": False})
        return out

    def _c(self, e):
        deg, b = self.params["deg"], self.params["b"]
        return sp.factor(sp.cancel(e.xreplace({deg: sp.Symbol("c", positive=True) - b})))


def _z_w(st: DroneSetting):
    cfg = st.cfg
    names = [("E_theta", st.e["e_theta"]), ("xi_theta", st.state("xi_theta")),
             ("E_omega", st.e["e_omega"]), ("xi_omega", st.state("xi_omega"))]
    if not cfg.antisat:
        names = [names[0], names[2]]
    w = [("D~", st.v["dtilde"]), ("dU", st.v["delta_u"])]
    if cfg.omega_dot == "estimated":
        w.append(("sum_j a_ij D~_j", st.v["s_dtilde"]))
    elif cfg.omega_dot == "none":
        w.append(("sum_j a_ij Omega_j'", st.v["s_domega_true"]))
    return names, w


def derive(cfg: LawConfig) -> Derivation:
    """Compute ``A``, ``B`` for one follower and prove ``z' = A z + B w`` (see module docstring)."""
    st = DroneSetting(cfg)
    s, e = st.law.sym, st.e
    zs, ws = _z_w(st)
    # new coordinates for theta and omega: E~_theta and E~_omega themselves
    Et, Eo = ca.SX.sym("Et", 3), ca.SX.sym("Eo", 3)
    xi_t, xi_o = st.state("xi_theta"), st.state("xi_omega")
    c = e["c"]
    theta_z = (Et + s["s_theta"] + s["b"] * s["theta0"] + xi_t) / c       # inverts E~_theta's definition
    omega_id_z = ca.substitute(e["omega_id"], s["theta"], theta_z)
    omega_z = Eo + omega_id_z + xi_o                                       # inverts E~_omega's definition

    def to_z(expr):
        ex = st.present(expr)
        return ca.substitute(ex, ca.vertcat(s["theta"], s["omega"]), ca.vertcat(theta_z, omega_z))

    z_new = []
    for name, ex in zs:
        z_new.append(Et if name == "E_theta" else Eo if name == "E_omega" else ex)
    zdot = ca.vertcat(*[to_z(st.ddt(ex)) for _, ex in zs])
    zvec = ca.vertcat(*z_new)
    wvec = ca.vertcat(*[ex for _, ex in ws])
    A = ca.jacobian(zdot, zvec)
    B = ca.jacobian(zdot, wvec)
    resid = zdot - ca.mtimes(A, zvec) - ca.mtimes(B, wvec)
    vdot_z = to_z(st.ddt(0.5 * (ca.sumsqr(e["e_theta"]) + ca.sumsqr(xi_t) + ca.sumsqr(e["e_omega"]) + ca.sumsqr(xi_o))))
    # to SymPy: every free symbol that remains
    p = st.law.inputs["p"]
    groups = [("z", zvec), ("w", wvec), ("p", p)]
    rest = [sym for sym in ca.symvar(ca.vertcat(ca.vec(A), ca.vec(B), resid, vdot_z))
            if not any(ca.depends_on(g, sym) for _, g in groups)]
    z_labels = [f"{nm}.{a}" for nm, _ in zs for a in AXES]
    w_labels = [f"{nm}.{a}" for nm, _ in ws for a in AXES]
    p_labels = st.law.params.labels()
    pos = {lab for lab in p_labels if not lab.startswith(("u_lower", "u_upper", "deg", "b"))}
    zsym = [sp.Symbol(sympy_name(lab), real=True) for lab in z_labels]
    wsym = [sp.Symbol(sympy_name(lab), real=True) for lab in w_labels]
    psym = [sp.Symbol(sympy_name(lab), positive=True) if lab in pos else
            sp.Symbol(lab, nonnegative=True) if lab in ("deg", "b") else sp.Symbol(sympy_name(lab), real=True)
            for lab in p_labels]
    rsym = [sp.Symbol(f"r{k}_{r.name()}", real=True) for k, r in enumerate(rest)]
    fun = ca.Function("derive", [zvec, wvec, p, ca.vertcat(*rest) if rest else ca.SX(0, 1)],
                      [ca.vec(A), ca.vec(B), resid, vdot_z])
    Af, Bf, Rf, Vf = function_to_sympy(fun, [zsym, wsym, psym, rsym])
    nz, nw = len(zsym), len(wsym)
    Am = sp.Matrix(nz, nz, lambda i, j: _simplify(Af[i + j * nz]))
    Bm = sp.Matrix(nz, nw, lambda i, j: _simplify(Bf[i + j * nz]))
    identity = all(_simplify(r) == 0 for r in Rf)
    free = not (set().union(*[x.free_symbols for x in list(Am) + list(Bm)]) & (set(zsym) | set(wsym) | set(rsym)))
    vdot = _simplify(Vf[0])
    return Derivation(cfg, z_labels, w_labels, Am, Bm, identity, free, vdot, zsym, wsym,
                      dict(zip(p_labels, psym)), st)


def _young_weights(der: Derivation) -> list:
    """The paper's Young weights: 1/2 |E~_omega|^2 + 1/2 |D~|^2 and 1/2 |xi_omega|^2 + 1/2 |G dU|^2."""
    J = [der.params[f"inertia.{a}"] for a in AXES]
    k = []
    for lab in der.w_labels:
        name, ax = lab.rsplit(".", 1)
        k.append(J[AXES.index(ax)] ** 2 if name == "dU" else sp.Integer(1))
    return k


def conditions(der: Derivation) -> dict:
    """Gain conditions for ``M(alpha = 0) > 0`` per axis: its LDL pivots, in the parameters."""
    K = sp.diag(*_young_weights(der))
    M = -(der.Q + der.B * K * der.B.T / 2)
    out = {}
    n_per = len(der.z) // 3
    for k, ax in enumerate(AXES):
        idx = [j * 3 + k for j in range(n_per)]
        sub = M.extract(idx, idx)
        pivots = _ldl_pivots(sub)
        out[ax] = [der._c(pv) for pv in pivots]
    return out


def _ldl_pivots(M: sp.Matrix) -> list:
    """Pivots of the LDL^T factorisation (Gaussian elimination without pivoting)."""
    M = sp.Matrix(M)
    n = M.shape[0]
    piv = []
    for k in range(n):
        d = sp.cancel(M[k, k])
        piv.append(d)
        if d == 0:
            continue
        for i in range(k + 1, n):
            f = M[i, k] / d
            for j in range(k + 1, n):
                M[i, j] = sp.cancel(M[i, j] - f * M[k, j])
    return piv


def _ldl_exact(M: sp.Matrix):
    """Exact ``M = L D L^T`` (rational M) or None if a pivot is negative or zero with non-zero column."""
    n = M.shape[0]
    L = sp.eye(n)
    D = [sp.Integer(0)] * n
    A = sp.Matrix(M)
    for k in range(n):
        D[k] = A[k, k]
        if D[k] < 0:
            return None
        if D[k] == 0:
            if any(A[i, k] != 0 for i in range(k + 1, n)):
                return None
            continue
        for i in range(k + 1, n):
            L[i, k] = A[i, k] / D[k]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                A[i, j] = A[i, j] - L[i, k] * D[k] * L[j, k]
    return L, D


@dataclass
class Certificate:
    """``V' <= -alpha V + gamma`` for one scenario, with an exact per-drone proof."""

    protocol: str
    alpha: sp.Rational                 # certified (rational)
    alpha_max: float                   # 2 min lambda_min(M(0)) over drones and axes
    alpha_paper: float
    drones: list                       # per drone: dict(subs, L, D, young, identity)
    gamma_words: str
    conditions_ok: bool
    der: Derivation = field(repr=False)

    def identity(self, i: int) -> sp.Expr:
        """The expression that must vanish identically for drone ``i`` (0-based)."""
        return self.drones[i]["identity"]

    def verify(self) -> tuple[bool, str]:
        """Re-check every drone's decomposition by exact expansion."""
        bad = [i + 1 for i, d in enumerate(self.drones) if sp.expand(d["identity"]) != 0]
        if bad:
            return False, f"decomposition does not expand to 0 for drone(s) {bad}"
        return True, (f"for every drone, V_i' + alpha V_i - sum_m w_m^2/(2 k_m) + (LDL^T sum of squares in z) + "
                      f"(Young completion squares) expands to exactly 0 with alpha = {self.alpha} and D >= 0")

    def to_dict(self) -> dict:
        return {"protocol": self.protocol, "alpha": str(self.alpha), "alpha_float": float(self.alpha),
                "alpha_max": self.alpha_max, "alpha_paper": self.alpha_paper, "gamma": self.gamma_words,
                "conditions_ok": self.conditions_ok,
                "drones": [{"drone": k + 1, "pivots": [str(x) for x in d["D"]], "c": str(d["c"])}
                           for k, d in enumerate(self.drones)]}


def _rat(x: float) -> sp.Rational:
    return sp.Rational(Fraction(x).limit_denominator(10 ** 9))


def certify(scenario, protocol: str = "SIDO", der: Derivation | None = None) -> Certificate:
    """Largest alpha and an exact certificate for the scenario's gains and graph (exact Omega_id' mode)."""
    cfg = scenario.protocol(protocol).with_(omega_dot="exact")
    der = der or derive(cfg)
    topo = scenario.topology
    K = _young_weights(der)
    per = []
    lam = []
    for i in range(scenario.n):
        g, dr = scenario.gains[i], scenario.drones[i]
        vals = {"deg": topo.in_degree[i], "b": topo.pinning[i]}
        for name in ("k_theta", "k_omega", "p_theta", "p_omega", "h1", "h2"):
            for k, a in enumerate(AXES):
                vals[f"{name}.{a}"] = getattr(g, name)[k]
        for k, a in enumerate(AXES):
            vals[f"inertia.{a}"] = dr.inertia[k]
        subs = {der.params[lab]: _rat(float(v)) for lab, v in vals.items() if lab in der.params}
        Kn = sp.diag(*[kk.xreplace(subs) for kk in K])
        M0 = (-(der.Q + der.B * Kn * der.B.T / 2)).xreplace(subs)
        lam.append(min(np.linalg.eigvalsh(np.array(M0.evalf(), dtype=float))))
        per.append((subs, Kn, M0))
    alpha_max = 2 * min(lam)
    alpha = _rat(alpha_max * (1 - 1e-9)) if alpha_max > 0 else sp.Integer(0)
    if alpha_max > 0 and alpha > _rat(alpha_max):
        alpha = _rat(alpha_max * (1 - 1e-6))
    drones = []
    ok_all = alpha_max > 0
    z = sp.Matrix(der.z)
    w = sp.Matrix(der.w)
    for i, (subs, Kn, M0) in enumerate(per):
        M = M0 - alpha / 2 * sp.eye(len(der.z))
        fact = _ldl_exact(M) if ok_all else None
        if fact is None:
            ok_all = False
            drones.append({"subs": subs, "L": None, "D": [], "identity": sp.nan, "c": topo.gain_sum[i]})
            continue
        L, D = fact
        y = L.T * z
        sos = sum(D[j] * y[j] ** 2 for j in range(len(D)))
        Btz = (der.B.xreplace(subs)).T * z
        young = sum((Kn[m, m] * Btz[m] - w[m]) ** 2 / (2 * Kn[m, m]) for m in range(len(der.w)))
        slack = sum(w[m] ** 2 / (2 * Kn[m, m]) for m in range(len(der.w)))
        V = sum(zz ** 2 for zz in der.z) / 2
        identity = der.vdot.xreplace(subs) + alpha * V - slack + sos + young
        drones.append({"subs": subs, "L": L, "D": D, "identity": identity, "c": topo.gain_sum[i]})
    g0 = scenario.gains
    alpha_paper = min(min(min(g.k_theta), min(g.k_omega) - 0.5, min(g.p_theta), min(g.p_omega) - 0.5) for g in g0)
    words = ("gamma = sum_i (D~bar_i^2 + ||G_i||^2 Delta U-bar_i^2) / 2, with |D~_i| <= D~bar_i and "
             "||Delta U_i|| <= Delta U-bar_i (the paper's gamma lacks the D~ term)")
    return Certificate(protocol, alpha, float(alpha_max), float(alpha_paper), drones, words, ok_all, der)


def vdot_along(formation):
    """``(x, t) -> (V_i, V_i', D~, Delta U)`` per drone along the closed loop, from the formation.

    ``V_i'`` is the exact time derivative of ``V_i(x, t)`` along ``x' = f(x, t)`` (automatic
    differentiation of the formation's right-hand side), independent of :func:`derive`.
    """
    lay = formation.signal_layout
    x = ca.MX.sym("x", formation.layout.size)
    t = ca.MX.sym("t")
    xdot, sig = formation.rhs(x, t)
    n = formation.n
    V = []
    for i in range(1, n + 1):
        parts = [sig[lay.slice(i, name)] for name in ("e_theta", "xi_theta", "e_omega", "xi_omega")]
        V.append(0.5 * sum(ca.sumsqr(p) for p in parts))
    V = ca.vertcat(*V)
    Vdot = ca.jtimes(V, ca.vertcat(x, t), ca.vertcat(xdot, 1))
    dt = ca.vertcat(*[sig[lay.slice(i, "d_hat")] - sig[lay.slice(i, "d")] for i in range(1, n + 1)])
    du = ca.vertcat(*[sig[lay.slice(i, "u_sat")] - sig[lay.slice(i, "u_cmd")] for i in range(1, n + 1)])
    return ca.Function("vdot_along", [x, t], [V, Vdot, dt, du], ["x", "t"], ["V", "Vdot", "dtilde", "delta_u"])
