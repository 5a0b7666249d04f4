"""Simulation of a :class:`~symform.closedloop.Formation` with CasADi (the *how*).

Fixed-step methods (``"rk4"``, default, and ``"euler"``) are built as one CasADi function
for the whole run: one step (the formation's right-hand side, plus the per-step metric
accumulator of :mod:`symform.metrics`) folded over the ``sample_every`` steps of a stored
sample interval, that fold repeated with ``mapaccum`` over the intervals. A run is **one**
CasADi call (or a few, when progress is shown); nothing steps from Python, and only the
decimated samples and the per-interval aggregates are kept.

``"cvodes"`` (SUNDIALS, variable step) is available for smooth variants. With the
sliding-mode terms its Newton iteration meets the infinite Jacobian of ``|x|^(1/2)`` at 0
(TRAPS.md); its failure is reported as :class:`~symform.errors.IntegrationError` with what to
try. Its metrics are computed from the stored samples only (it has no fixed steps).
"""
from __future__ import annotations

import json
import math
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from . import __version__
from .errors import IntegrationError, ParameterError, ProblemList, ResultFileError
from .layout import FormationLayout
from .metrics import AGG_BLOCK, accumulator, initial_aggregate

__all__ = ["METHODS", "simulate", "SimulationResult", "check_time_grid"]

METHODS = {
    "rk4": "classical Runge-Kutta 4, fixed step (default; suited to the sliding-mode terms)",
    "euler": "explicit Euler, fixed step",
    "cvodes": "SUNDIALS CVODES, variable step (smooth right-hand sides only)",
}

#: Expand the formation to a flat SX graph up to this many drones (faster in the CasADi VM);
#: above it the per-drone kernel stays mapped (MX), which keeps the graph linear in N.
EXPAND_UP_TO = 16


def check_time_grid(dt, horizon, sample_every) -> int:
    """Validate the time grid; return the number of steps."""
    p = ProblemList("time grid")
    ok = True
    for name, v in (("dt", dt), ("horizon", horizon)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not np.isfinite(v) or v <= 0:
            p.add(name, "a positive finite number of seconds", v)
            ok = False
    if isinstance(sample_every, bool) or not isinstance(sample_every, (int, np.integer)) or sample_every < 1:
        p.add("sample_every", "a positive integer (steps per stored sample)", sample_every)
        ok = False
    p.raise_if_any(ParameterError)
    if dt > horizon:
        p.add("dt", f"a step no larger than the horizon ({horizon:g} s)", dt)
        p.raise_if_any(ParameterError)
    n = int(round(horizon / dt))
    if not math.isclose(n * dt, horizon, rel_tol=1e-9, abs_tol=0.0):
        p.add("horizon", f"a whole number of steps of dt = {dt:g} s (e.g. {n * dt:g} s)", horizon)
    elif n % sample_every:
        p.add("sample_every", f"a divisor of the number of steps ({n})", sample_every)
    p.raise_if_any(ParameterError)
    del ok
    return n


def simulate(formation, x0=None, *, dt: float, horizon: float, sample_every: int = 10,
             method: str = "rk4", progress: Callable[[float, str], None] | None = None,
             meta: dict | None = None) -> "SimulationResult":
    """Simulate the formation from ``x0`` over ``[0, horizon]``.

    Parameters
    ----------
    formation : Formation
    x0 : array_like, shape (formation.layout.size,), optional
        Flat initial state; default ``formation.initial_state(0, 0)``.
    dt : float
        Integration step in s (fixed-step methods) or output resolution (cvodes).
    horizon : float
        Final time in s, a whole number of steps.
    sample_every : int
        Steps per stored sample; ``horizon / dt`` must be a multiple of it.
    method : str
        One of :data:`METHODS`.
    progress : callable, optional
        ``progress(fraction, message)``; when given the run is split into up to 20 calls of
        the same CasADi function and reported after each.
    meta : dict, optional
        Extra metadata stored with the result (scenario name, TOML text...).

    Returns
    -------
    SimulationResult
    """
    if method not in METHODS:
        raise ParameterError(f"method: expected one of {', '.join(map(repr, METHODS))}, received {method!r}")
    n_steps = check_time_grid(dt, horizon, sample_every)
    n_chunks = n_steps // sample_every
    if x0 is None:
        x0 = formation.initial_state(np.zeros((formation.n, 3)), np.zeros((formation.n, 3)))
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.shape != (formation.layout.size,):
        raise ParameterError(f"x0: expected a flat state of length {formation.layout.size} "
                             f"({formation.n} drones x {formation.layout.block.size}), received shape {x0.shape}")
    bad = np.nonzero(~np.isfinite(x0))[0]
    if len(bad):
        labels = formation.layout.labels()
        raise ParameterError("x0: expected finite initial conditions, received "
                             + ", ".join(f"{labels[k]} = {x0[k]}" for k in bad[:10]))
    wall = _time.perf_counter()
    if method == "cvodes":
        data = _run_cvodes(formation, x0, dt, horizon, sample_every, n_chunks)
    else:
        data = _run_fixed(formation, x0, dt, sample_every, n_chunks, method, progress)
    wall = _time.perf_counter() - wall
    info = dict(meta or {})
    info.update({
        "protocol": formation.config.name, "law": _law_dict(formation.config), "method": method,
        "dt": float(dt), "horizon": float(horizon), "sample_every": int(sample_every),
        "steps": int(n_steps), "wall_time_s": wall, "loop_sweeps": formation.sweeps,
        "symform_version": __version__, "casadi_version": ca.__version__,
        "u_lower": formation.bounds()[0].tolist(), "u_upper": formation.bounds()[1].tolist(),
    })
    result = SimulationResult(time=data["time"], x=data["x"], signals=data["signals"],
                              aggregates=data["agg"], steps_per_chunk=data["steps"],
                              layout=formation.layout, signal_layout=formation.signal_layout, meta=info)
    _check_finite(result, formation)
    res = result.signal("loop_residual")
    if np.nanmax(np.abs(res)) > 1e-9 * max(1.0, float(np.nanmax(np.abs(result.signal("u_cmd"))))):
        raise IntegrationError(
            f"the neighbour-acceleration loop was not solved to tolerance: residual up to "
            f"{np.nanmax(np.abs(res)):.3g} N m (contraction rate {formation.contraction:.4g}, "
            f"{formation.sweeps} sweeps)", result=result)
    return result


def _law_dict(cfg) -> dict:
    return {"name": cfg.name, "observer": cfg.observer, "antisat": cfg.antisat, "omega_dot": cfg.omega_dot,
            "ido_observer_input": cfg.ido_observer_input, "observer_init": cfg.observer_init}


# ---------------------------------------------------------------------- fixed step
def _step_function(formation, dt: float, method: str) -> ca.Function:
    nx = formation.layout.size
    nagg = AGG_BLOCK.size * formation.n
    z = ca.MX.sym("z", nx + nagg + 1)                 # [x; agg; k]
    x, agg, k = z[:nx], z[nx:nx + nagg], z[nx + nagg]
    t = k * dt
    f = formation.rhs
    k1, sig = f(x, t)
    if method == "rk4":
        fx = lambda xx, tt: f(xx, tt)[0]  # noqa: E731
        k2 = fx(x + (dt / 2) * k1, t + dt / 2)
        k3 = fx(x + (dt / 2) * k2, t + dt / 2)
        k4 = fx(x + dt * k3, t + dt)
        x_next = x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        x_next = x + dt * k1
    agg_next = accumulator(formation)(agg, sig, t)
    step = ca.Function("step", [z], [ca.vertcat(x_next, agg_next, k + 1)], ["z"], ["z_next"])
    if formation.n <= EXPAND_UP_TO:
        step = step.expand()
    return step


def _sim_function(formation, dt, sample_every, n_chunks, method) -> ca.Function:
    key = ("fixed", float(dt), int(sample_every), int(n_chunks), method)
    cache = formation.__dict__.setdefault("_sim_cache", {})
    if key in cache:
        return cache[key]
    nx = formation.layout.size
    chunk = _step_function(formation, dt, method).fold(sample_every)
    y = ca.MX.sym("y", nx + 1)                          # [x; k]
    x, k = y[:nx], y[nx]
    agg0 = ca.DM(initial_aggregate(formation.n))
    z_end = chunk(ca.vertcat(x, agg0, k))
    nagg = agg0.numel()
    sig0 = formation.rhs(x, k * dt)[1]
    out = ca.Function("chunk", [y], [ca.vertcat(z_end[:nx], z_end[nx + nagg]), sig0, z_end[nx:nx + nagg]],
                      ["y"], ["y_next", "signals", "agg"])
    sim = out.mapaccum("sim", n_chunks)
    cache[key] = sim
    return sim


def _run_fixed(formation, x0, dt, sample_every, n_chunks, method, progress):
    segs = 1
    if progress is not None:
        segs = next(d for d in range(min(20, n_chunks), 0, -1) if n_chunks % d == 0)
    per = n_chunks // segs
    sim = _sim_function(formation, dt, sample_every, per, method)
    y = np.concatenate([x0, [0.0]])
    xs, sigs, aggs = [], [], []
    for s in range(segs):
        Y, S, A = sim(y)
        Y, S, A = np.array(Y), np.array(S), np.array(A)
        xs.append(np.column_stack([y[:-1], Y[:-1, :-1]]))
        sigs.append(S)
        aggs.append(A)
        y = Y[:, -1]
        if progress is not None:
            progress((s + 1) / segs, f"{(s + 1) * per * sample_every} / {n_chunks * sample_every} steps")
        if not np.all(np.isfinite(y)):
            break
    x_T = y[:-1]
    sig_T = np.array(formation.rhs(x_T, n_chunks * sample_every * dt)[1]).ravel()
    X = np.concatenate(xs, axis=1).T
    S = np.concatenate(sigs, axis=1).T
    A = np.concatenate(aggs, axis=1).T
    m = X.shape[0]                                   # chunks actually run
    X = np.vstack([X, x_T])
    S = np.vstack([S, sig_T])
    time = np.arange(m + 1) * (sample_every * dt)
    return {"time": time, "x": X, "signals": S, "agg": A, "steps": np.full(m, sample_every)}


# ---------------------------------------------------------------------- cvodes
def _run_cvodes(formation, x0, dt, horizon, sample_every, n_chunks):
    x = ca.MX.sym("x", formation.layout.size)
    t = ca.MX.sym("t")
    xdot = formation.rhs(x, t)[0]
    grid = np.arange(1, n_chunks + 1) * (sample_every * dt)
    try:
        integ = ca.integrator("cvodes_sim", "cvodes", {"x": x, "t": t, "ode": xdot}, 0.0, grid,
                              {"error_on_fail": True})
        X = np.array(integ(x0=x0)["xf"]).T
    except RuntimeError as exc:
        raise IntegrationError(
            "cvodes failed on this closed loop: " + str(exc).strip().splitlines()[-1][:300]
            + ". Its Newton iteration needs the Jacobian, which is infinite or NaN where "
              "|x|^(1/2) sgn(x) terms of the differentiator/observer pass through 0, and the "
              "sign() terms chatter. Use method='rk4' with a fixed step (the default), or cvodes "
              "only on a smooth variant (no observer, no saturation).") from None
    X = np.vstack([x0, X])
    S = np.array(formation.rhs.map(X.shape[0])(X.T, np.concatenate([[0.0], grid]))[1]).T
    acc = accumulator(formation)
    agg0 = initial_aggregate(formation.n)
    A = np.array([np.array(acc(agg0, S[k], k * sample_every * dt)).ravel() for k in range(n_chunks)])
    return {"time": np.concatenate([[0.0], grid]), "x": X, "signals": S, "agg": A,
            "steps": np.ones(n_chunks, dtype=int)}


def _check_finite(result, formation) -> None:
    bad_rows = np.nonzero(~np.all(np.isfinite(result.x), axis=1))[0]
    if len(bad_rows) == 0:
        return
    r = bad_rows[0]
    labels = formation.layout.labels()
    bad = [labels[k] for k in np.nonzero(~np.isfinite(result.x[r]))[0][:5]]
    t_bad = result.time[r]
    t_ok = result.time[r - 1] if r > 0 else None
    raise IntegrationError(
        f"the simulation diverged: non-finite state at t = {t_bad:.6g} s (last finite sample at "
        f"t = {t_ok:.6g} s) in {', '.join(bad)}. Try a smaller dt (the explicit method is "
        f"stable only for |lambda| dt below about 2.8 for rk4, 2 for euler), or check the gains.",
        result=result.truncated(r))


# ---------------------------------------------------------------------- the result
@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Decimated trace and per-interval aggregates of one run (the *result*).

    Attributes
    ----------
    time : ndarray, shape (n_s,)
        Sample times (s): the start of every stored interval, and the horizon.
    x : ndarray, shape (n_s, n_x)
        Flat states at the sample times (layout :attr:`layout`).
    signals : ndarray, shape (n_s, n_sig)
        Output signals at the sample times (layout :attr:`signal_layout`).
    aggregates : ndarray, shape (n_s - 1, 9 N)
        Per-interval accumulations of :data:`symform.metrics.AGG_BLOCK`.
    steps_per_chunk : ndarray, shape (n_s - 1,)
        Integration steps aggregated in each interval.
    meta : dict
        Method, dt, horizon, protocol, law options, wall time, versions, scenario.
    """

    time: np.ndarray
    x: np.ndarray
    signals: np.ndarray
    aggregates: np.ndarray
    steps_per_chunk: np.ndarray
    layout: FormationLayout
    signal_layout: FormationLayout
    meta: dict

    # -------------------------------------------------------------- queries
    @property
    def n(self) -> int:
        return self.layout.n

    @property
    def protocol(self) -> str:
        return self.meta.get("protocol", "")

    @property
    def dt(self) -> float:
        return float(self.meta["dt"])

    @property
    def horizon(self) -> float:
        return float(self.meta["horizon"])

    @property
    def chunk_edges(self) -> np.ndarray:
        return self.time

    @property
    def agg_layout(self) -> FormationLayout:
        return FormationLayout(AGG_BLOCK, self.n)

    def state(self, name: str) -> np.ndarray:
        """State field of every drone, shape (n_s, N, size)."""
        return self.layout.get(self.x, name)

    def signal(self, name: str) -> np.ndarray:
        """Signal of every drone, shape (n_s, N, size), or a shared signal, shape (n_s, size)."""
        return self.signal_layout.get(self.signals, name)

    def aggregate(self, name: str) -> np.ndarray:
        """Per-interval aggregate, shape (n_s - 1, N, size)."""
        return self.agg_layout.get(self.aggregates, name)

    def __getitem__(self, label: str) -> np.ndarray:
        """One scalar series by label, e.g. ``'theta[2].roll'`` (state) or ``'u_cmd[1].yaw'`` (signal)."""
        try:
            return self.x[:, self.layout.label_index(label)]
        except KeyError:
            return self.signals[:, self.signal_layout.label_index(label)]

    def truncated(self, n_samples: int) -> "SimulationResult":
        """The first ``n_samples`` samples (for saving what a failed run computed)."""
        n_samples = max(int(n_samples), 1)
        return SimulationResult(self.time[:n_samples], self.x[:n_samples], self.signals[:n_samples],
                                self.aggregates[:n_samples - 1], self.steps_per_chunk[:n_samples - 1],
                                self.layout, self.signal_layout, dict(self.meta, truncated=True))

    # -------------------------------------------------------------- files
    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``path.npz`` (arrays) and ``path.json`` (metadata and layouts), atomically."""
        path = Path(path)
        if path.suffix in (".npz", ".json"):
            path = path.with_suffix("")
        path.parent.mkdir(parents=True, exist_ok=True)
        npz, js = path.with_suffix(".npz"), path.with_suffix(".json")
        tmp = npz.with_name(npz.name + ".tmp")
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, time=self.time, x=self.x, signals=self.signals,
                                aggregates=self.aggregates, steps_per_chunk=self.steps_per_chunk)
        tmp.replace(npz)
        doc = {"format": "symform-result", "version": 1, "meta": self.meta,
               "layout": self.layout.to_dict(), "signal_layout": self.signal_layout.to_dict(),
               "arrays": {"time": "s", "x": self.layout.labels(), "signals": self.signal_layout.labels()}}
        tmp = js.with_name(js.name + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1, default=_json_default))
        tmp.replace(js)
        return npz, js

    @classmethod
    def load(cls, path: str | Path) -> "SimulationResult":
        """Read a result written by :meth:`save`."""
        path = Path(path)
        if path.suffix in (".npz", ".json"):
            path = path.with_suffix("")
        npz, js = path.with_suffix(".npz"), path.with_suffix(".json")
        for p in (npz, js):
            if not p.exists():
                raise ResultFileError(f"cannot load result {path}: expected {npz.name} and {js.name}, "
                                      f"{p.name} is missing")
        try:
            doc = json.loads(js.read_text())
        except json.JSONDecodeError as exc:
            raise ResultFileError(f"{js}: expected JSON written by symform, received invalid JSON ({exc})") from None
        if doc.get("format") != "symform-result":
            raise ResultFileError(f"{js}: expected format 'symform-result', received {doc.get('format')!r}")
        with np.load(npz, allow_pickle=False) as d:
            arrays = {k: d[k] for k in ("time", "x", "signals", "aggregates", "steps_per_chunk")}
        return cls(layout=FormationLayout.from_dict(doc["layout"]),
                   signal_layout=FormationLayout.from_dict(doc["signal_layout"]), meta=doc["meta"], **arrays)

    def to_csv(self, path: str | Path, what: str = "all") -> Path:
        """Write a CSV with a ``time`` column and one column per label (``what``: states, signals, all)."""
        if what not in ("states", "signals", "all"):
            raise ParameterError(f"what: expected 'states', 'signals' or 'all', received {what!r}")
        cols, labels = [self.time[:, None]], ["time"]
        if what in ("states", "all"):
            cols.append(self.x)
            labels += self.layout.labels()
        if what in ("signals", "all"):
            cols.append(self.signals)
            labels += ["sig:" + s if what == "all" and s in labels else s for s in self.signal_layout.labels()]
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        np.savetxt(tmp, np.hstack(cols), delimiter=",", header=",".join(labels), comments="", fmt="%.17g")
        tmp.replace(path)
        return path


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot store {type(o).__name__} in result metadata")
