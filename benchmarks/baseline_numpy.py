"""The NumPy baseline: the same closed loop as ``baseline.c``, stepping RK4 from Python.

Written as a careful NumPy user would: the drones are vectorised (arrays of shape (N, 3)),
``U`` is affine in the neighbour accelerations (``U = q + (J / c) s_domega``), so the exact
``Omega_id'`` mode solves the loop level by level with a few array operations per level,
and neighbour sums are matrix products (dense for small N, ``scipy.sparse`` beyond). Every
step accumulates the same metrics as symform and the state is stored every
``sample_every`` steps. SIDO, exact mode, the paper's drone, gains, leader and disturbance.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sps

from symform import law, model, observer

DENSE_UP_TO = 64
NX, NAGG = 30, 19


def _sig(x, a):
    return np.abs(x) ** a * np.sign(x)


class NumpyBaseline:
    """The closed loop for one acyclic topology."""

    def __init__(self, topology, drone: model.DroneParams = model.PAPER_DRONE, gains: law.Gains = law.PAPER_GAINS,
                 diff: observer.DifferentiatorConfig = observer.PAPER_DIFFERENTIATOR):
        if not topology.is_acyclic:
            raise ValueError("the NumPy baseline solves the exact mode level by level: acyclic graphs only")
        n = self.n = topology.n
        A = topology.adjacency
        self.A = A if n <= DENSE_UP_TO else sps.csr_matrix(A)
        self.deg = A.sum(axis=1)[:, None]
        self.b = topology.pinning[:, None]
        self.c = self.deg + self.b
        self.J, self.lo, self.hi = drone.inertia, drone.u_lower, drone.u_upper
        self.G = 1.0 / self.J
        g = diff.gains(diff.rho_array)
        self.g0, self.g1, self.g2 = g
        self.kth, self.kom, self.pth, self.pom = (np.array(v) for v in
                                                  (gains.k_theta, gains.k_omega, gains.p_theta, gains.p_omega))
        self.h1, self.h2 = np.array(gains.h1), np.array(gains.h2)
        level = np.zeros(n, dtype=int)
        for i in topology.topological_order:
            nb = topology.in_neighbours(i)
            if nb:
                level[i] = 1 + max(level[j] for j in nb)
        self.levels = [np.nonzero(level == k)[0] for k in range(level.max() + 1)]
        self.rows = [self.A[idx] for idx in self.levels]        # neighbour rows of each level
        ii, jj = np.nonzero(A)
        self.edges = (ii, jj, A[ii, jj])

    def rhs(self, X, t, signals=False):
        """``X``: (N, 30); returns ``xdot`` (N, 30) and, with ``signals``, what the metrics need."""
        th, om, xt, xo = X[:, 0:3], X[:, 3:6], X[:, 6:9], X[:, 9:12]
        zo, dh, eta = X[:, 12:15], X[:, 15:18], X[:, 18:21]
        s0, s1, s2 = X[:, 21:24], X[:, 24:27], X[:, 27:30]
        th0, dth0, ddth0 = 0.2 * np.sin(0.5 * t), 0.1 * np.cos(0.5 * t), -0.05 * np.sin(0.5 * t)
        A, c, b, deg, J, G = self.A, self.c, self.b, self.deg, self.J, self.G
        s_th, s_om = A @ th, A @ om
        p, q, r = om[:, 0], om[:, 1], om[:, 2]
        f = np.column_stack([(J[1] - J[2]) * q * r / J[0], (J[2] - J[0]) * p * r / J[1], (J[0] - J[1]) * p * q / J[2]])
        e_th = deg * th - s_th + b * (th - th0) - xt
        om_id = (-self.kth * e_th + s_om + b * dth0 - self.pth * xt) / c
        xt_dot = -self.pth * xt + c * xo
        e_th_dot = c * om - s_om - b * dth0 - xt_dot
        base_id_dot = (-self.kth * e_th_dot + b * ddth0 - self.pth * xt_dot) / c     # Omega_id' without s_domega
        e_om = om - om_id - xo
        rest = self.kom * e_om + f + dh + self.pom * xo + c * (e_th - xt)
        D = 0.3 * np.sin(th * t) + 1.5 * np.sin(0.5 * t)
        u = np.empty_like(th)
        acc = np.zeros_like(th)
        s_do = np.zeros_like(th)
        for idx, rows in zip(self.levels, self.rows):      # the loop, level by level
            s_do[idx] = rows @ acc
            u[idx] = -(rest[idx] - base_id_dot[idx] - s_do[idx] / c[idx]) / G
            acc[idx] = f[idx] + G * np.clip(u[idx], self.lo, self.hi) + D[idx]
        us = np.clip(u, self.lo, self.hi)
        om_id_dot = base_id_dot + s_do / c
        mu0 = zo - e_om
        v0 = -self.g0 * _sig(s0 - mu0, 2.0 / 3.0) + s1
        v1 = -self.g1 * _sig(s1 - v0, 0.5) + s2
        mu1 = mu0 + s1
        xdot = np.hstack([om, acc, xt_dot, -self.pom * xo - c * xt + G * (us - u),
                          f + G * u + dh - om_id_dot + self.pom * xo + c * xt,
                          -self.h1 * _sig(mu1, 0.5) - self.h2 * eta - s1, np.sign(mu1),
                          v0, v1, -self.g2 * np.sign(s2 - v1)])
        if not signals:
            return xdot, None
        ii, jj, w = self.edges
        d2 = np.sum((th[ii] - th[jj]) ** 2, axis=1) * w
        cons = np.sqrt(np.bincount(ii, weights=d2, minlength=self.n))
        return xdot, {"track": th - th0, "cons": cons, "u": u, "dtilde": dh - D}

    def run(self, x0, dt: float, n_steps: int, sample_every: int) -> dict:
        """RK4 from Python; returns the stored states, the aggregates and the times."""
        n = self.n
        X = np.array(x0, dtype=float).reshape(n, NX)
        n_chunks = n_steps // sample_every
        xs = np.zeros((n_chunks + 1, NX * n))
        aggs = np.zeros((n_chunks, n, NAGG))
        c0, t0 = time.thread_time(), time.perf_counter()
        tick = 0
        for ch in range(n_chunks):
            xs[ch] = X.ravel()
            a = aggs[ch]
            a[:, 12] = -1.0
            for _ in range(sample_every):
                t = tick * dt
                k1, s = self.rhs(X, t, signals=True)
                e = np.abs(s["track"])
                a[:, 0:3] = np.maximum(a[:, 0:3], e)
                a[:, 3:6] += e * e
                a[:, 6] = np.maximum(a[:, 6], s["cons"])
                a[:, 7] += s["cons"] ** 2
                out = (s["u"] > self.hi) | (s["u"] < self.lo)
                anyo = out.any(axis=1)
                a[:, 8] += anyo
                a[:, 9:12] += out
                a[anyo, 12] = t
                a[:, 13:16] = np.maximum(a[:, 13:16], np.abs(s["dtilde"]))
                a[:, 16:19] = np.maximum(a[:, 16:19], np.abs(s["u"]))
                k2 = self.rhs(X + (dt / 2) * k1, t + dt / 2)[0]
                k3 = self.rhs(X + (dt / 2) * k2, t + dt / 2)[0]
                k4 = self.rhs(X + dt * k3, t + dt)[0]
                X = X + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
                tick += 1
        xs[n_chunks] = X.ravel()
        return {"x": xs, "agg": aggs.reshape(n_chunks, -1), "wall": time.perf_counter() - t0,
                "cpu": time.thread_time() - c0}
