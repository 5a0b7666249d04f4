"""Faults in flight: what can go wrong (the *what*), and the pieces that put it into the loop.

A fault is part of a scenario: the ``[[faults]]`` array of tables of a scenario TOML file,
one table per fault, validated field by field (:func:`parse`, :func:`check`). Kinds:

``link_loss``   ``{kind = "link_loss", edge = [1, 2], start = 5.0, end = 8.0}``
    The link on which drone 2 receives from drone 1 (information flows 1 → 2; source 0 is the
    leader, i.e. the pinning b_20) carries nothing on ``[start, end)``: a_21 = 0 there.
    ``end`` is optional (never restored).
``switch``      ``{kind = "switch", at = 10.0, edges = [[0, 1], [1, 2], [2, 3], [3, 4]]}``
    From ``at`` on the communication graph is this edge list (``[source, target(, weight)]``,
    as ``[graph] edges``). Several switches make a switching topology. A switched-to graph may
    leave followers unreachable (see below).
``delay``       ``{kind = "delay", seconds = 0.01}``
    Every drone receives its neighbours' data ``Theta_j, Omega_j, Omega_j'`` ``seconds`` late,
    over the whole run. The leader's data (``Theta_0`` and its derivatives, known to the
    pinned drones as a reference) are not delayed: the leader is a virtual reference
    trajectory, not a transmitting vehicle.
``actuator``    ``{kind = "actuator", drone = 2, axis = "roll", effectiveness = 0.5, start = 3.0}``
    On ``[start, end)`` the plant applies ``effectiveness * sat(U)`` on that axis of that drone
    (a multiplicative loss of effectiveness, 0 <= effectiveness <= 1); the controller does not
    know it (it still believes sat(U) is applied: its auxiliary system and observer are
    unchanged). ``start`` defaults to 0, ``end`` to never.
``noise``       ``{kind = "noise", attitude_std = 1e-4, rate_std = 1e-3, seed = 1}``
    What each controller measures of its own attitude and rates is the true value plus
    Gaussian noise of these standard deviations (rad, rad/s), over the whole run; the plant is
    exact. A drone transmits what it measured, so its neighbours receive the noisy values too.

Discretisation (fixed-step methods only; every time must be a whole number of steps)
---------------------------------------------------------------------------------------
All fault quantities are held constant over an integration step and change only at step
boundaries: the step from ``t_k = k dt`` uses the graph, weights, effectiveness, noise and
delayed data of ``t_k`` in every Runge-Kutta stage (a zero-order hold at the step rate).
Time is the integer step count ``k`` (TRAPS.md), and the values are selected exactly
(``if_else`` chains on ``k``), so a weight switched back is exactly the original weight.

* Time-varying weights: the piecewise-constant ``a_ij(t)``, ``b_i0(t)`` and with them the law's
  ``deg_i = sum_j a_ij`` and ``b_i0`` (so ``c_i``) are kernel inputs computed from ``k``.
  The neighbour-acceleration loop is solved on the union of all graphs of the schedule:
  level by level when that union is acyclic (every graph of the schedule then is, in the same
  order), by Jacobi sweeps otherwise (:mod:`symform.closedloop`).
* Delay: ``seconds = d dt`` with ``d`` a whole number of steps. A ring buffer of ``d`` past
  samples of every drone's transmitted ``[Theta_m; Omega_m; Omega']`` (measured attitude and
  rates, transmitted acceleration, taken at each step's start) is part of the simulation's
  state; the data used in step ``k`` are those of step ``k - d``, held over the step. Before
  ``t = 0`` the drones are taken to have been at rest at their initial state (the buffer
  starts filled with ``[Theta_j(0); Omega_j(0); 0]``). A delay breaks the algebraic loop: no
  same-instant accelerations are needed.
* Noise: generated inside the simulation step (a run is one compiled call) by a
  counter-based hash of ``(k, drone, seed)`` (:func:`uniform`): rounds of exact integer
  arithmetic in doubles modulo the prime ``M = 2^26 - 5`` (every intermediate stays below
  2^53, so the VM, the compiled C and NumPy compute the same integers), six draws per drone
  and step, then Box-Muller (:func:`gaussian`). The same seed gives bit-identical runs; the
  noise of step ``k`` does not depend on the sample interval or the backend (it is white at
  the step rate: a smaller ``dt`` gives more, equally large, samples).

Unreachable followers
---------------------
Where the leader has no directed path to a follower under the graph in force (a lost link,
a switch), the follower is *unreachable*: :class:`FaultSchedule` lists which drones, and when,
before the run (:meth:`FaultSchedule.unreachable`), the simulation result carries the list
and the run continues for every drone. An unreachable drone that still receives from other
followers keeps running the law (``c_i > 0``): it follows them, not the leader. One that
receives from nobody and is not pinned has ``c_i = 0``, where the law's virtual control
divides by ``c_i``: such an *isolated* drone **holds its attitude** - it is given a virtual
leader frozen at the attitude it measured at the first step of its isolation
(``Theta_0 := Theta_hold``, ``Theta_0' = Theta_0'' = 0``) with weight ``b_i0 := 1``, and runs the
same law towards it. When a link returns it resumes the formation law at once. Nothing
divides by zero and no NaN is produced.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from .errors import ProblemList, ScenarioError, Text
from .layout import AXES, Block
from .options import FAULT_KINDS, OmegaDot

__all__ = ["KINDS", "LinkLoss", "Switch", "Delay", "ActuatorFault", "Noise", "Mode", "FaultSchedule",
           "UnreachableWarning", "parse", "check", "to_toml", "uniform", "gaussian", "noise_samples",
           "DYN_BLOCK", "FAULT_SIGNALS", "fault_kernel", "NOISE_MODULUS", "step_values", "step_values_at_time",
           "start_values", "step_noise", "weight_matrix", "schedule_summary", "whole_steps",
           "describe_unreachable", "from_dicts"]

#: The fault kinds of ``[[faults]]`` tables.
KINDS = FAULT_KINDS


class UnreachableWarning(UserWarning):
    """Followers the leader cannot reach at some time of the fault schedule (the run continues)."""


# ---------------------------------------------------------------------- field checks
def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _time(p: ProblemList, where: str, v, *, optional: bool = False):
    if v is None and optional:
        return None
    if not (_is_num(v) and math.isfinite(float(v)) and float(v) >= 0):
        p.add(where, "a time >= 0 in seconds" + (" (or leave it out)" if optional else ""), v)
        return None
    return float(v)


def _edge(p: ProblemList, where: str, e, *, weight: bool):
    """``[source, target]`` (or with a weight): integers, source >= 0, target >= 1, no self-loop."""
    shape = "[source, target, weight]" if weight else "[source, target]"
    ok_len = (2, 3) if weight else (2,)
    if not (isinstance(e, (list, tuple)) and len(e) in ok_len):
        p.add(where, f"{shape} (leader = 0, drones from 1; information flows source -> target)", e)
        return None
    s, t = e[0], e[1]
    w = e[2] if len(e) == 3 else 1.0
    good = True
    for label, v, lo in (("source", s, 0), ("target", t, 1)):
        if not (_is_int(v) and v >= lo):
            p.add(f"{where} {label}", f"an integer >= {lo} (leader = 0, drones from 1)", v)
            good = False
    if not (_is_num(w) and math.isfinite(float(w)) and float(w) > 0):
        p.add(f"{where} weight", "a positive finite number", w)
        good = False
    if good and s == t:
        p.add(where, "source != target (a drone does not receive from itself)", Text(f"{s}→{t}"))
        good = False
    return (int(s), int(t), float(w)) if good else None


# ---------------------------------------------------------------------- the faults
class _Fault:
    """Validation on construction: every problem of the fault's fields in one ScenarioError."""

    kind = ""

    def __post_init__(self):
        p = ProblemList(f"{self.kind} fault")
        self._check(p, self.kind)
        p.raise_if_any(ScenarioError)


class _Span:
    """A fault acting on ``[start, end)`` (``end = None``: to the end of the run)."""

    def _check_span(self, p: ProblemList, where: str) -> None:
        s = _time(p, f"{where}.start", self.start)
        end = _time(p, f"{where}.end", self.end, optional=True)
        if s is not None:
            object.__setattr__(self, "start", s)
        if self.end is not None and end is not None:
            object.__setattr__(self, "end", end)
            if s is not None and not end > s:
                p.add(f"{where}.end", f"a time after start = {s:g} s", end)

    def active(self, t: float) -> bool:
        return self.start <= t and (self.end is None or t < self.end)

    def times(self) -> list:
        return [self.start] + ([self.end] if self.end is not None else [])


@dataclass(frozen=True)
class LinkLoss(_Fault, _Span):
    """The link ``edge = (source, target)`` carries nothing on ``[start, end)``.

    ``source`` 0 is the leader (the pinning ``b_target,0``). ``end = None``: not restored. Times in s.
    """

    edge: tuple
    start: float
    end: float | None = None
    kind = "link_loss"

    def _check(self, p: ProblemList, where: str) -> None:
        e = _edge(p, f"{where}.edge", self.edge, weight=False)
        if e is not None:
            object.__setattr__(self, "edge", e[:2])
        self._check_span(p, where)

    def describe(self) -> str:
        s, t = self.edge
        src = "leader" if s == 0 else f"drone {s}"
        span = f"from {self.start:g} s" + (f" to {self.end:g} s" if self.end is not None else " (not restored)")
        return f"link {src} → drone {t} lost {span}"

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "edge": list(self.edge), "start": self.start}
        if self.end is not None:
            d["end"] = self.end
        return d


@dataclass(frozen=True)
class Switch(_Fault):
    """From ``at`` (s) on, the communication graph is ``edges`` (``(source, target[, weight])``, leader 0)."""

    at: float
    edges: tuple
    kind = "switch"

    def _check(self, p: ProblemList, where: str) -> None:
        a = _time(p, f"{where}.at", self.at)
        if a is not None:
            object.__setattr__(self, "at", a)
        if not isinstance(self.edges, (list, tuple)) or isinstance(self.edges, str):
            p.add(f"{where}.edges", "a list of [source, target] or [source, target, weight] (leader = 0)", self.edges)
            return
        out, seen = [], set()
        for k, e in enumerate(self.edges):
            parsed = _edge(p, f"{where}.edges[{k}]", e, weight=True)
            if parsed is None:
                out.append(tuple(e) if isinstance(e, (list, tuple)) else e)    # keeps the indices of messages
                continue
            if parsed[:2] in seen:
                p.add(f"{where}.edges[{k}]", "each edge once", Text(f"duplicate {parsed[0]}→{parsed[1]}"))
            seen.add(parsed[:2])
            out.append(parsed)
        object.__setattr__(self, "edges", tuple(out))

    def active(self, t: float) -> bool:
        return t >= self.at

    def times(self) -> list:
        return [self.at]

    def matrices(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        A, b = np.zeros((n, n)), np.zeros(n)
        for s, t, w in self.edges:
            if s == 0:
                b[t - 1] = w
            else:
                A[t - 1, s - 1] = w
        return A, b

    def describe(self) -> str:
        parts = [("leader" if s == 0 else str(s)) + f"→{t}" + ("" if w == 1.0 else f" (w={w:g})")
                 for s, t, w in self.edges]
        return f"graph switched at {self.at:g} s to " + (", ".join(parts) or "no edges")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "at": self.at,
                "edges": [[s, t] if w == 1.0 else [s, t, w] for s, t, w in self.edges]}


@dataclass(frozen=True)
class Delay(_Fault):
    """Neighbour data ``Theta_j, Omega_j, Omega_j'`` received ``seconds`` late (a whole number of steps)."""

    seconds: float
    kind = "delay"

    def _check(self, p: ProblemList, where: str) -> None:
        v = self.seconds
        if not (_is_num(v) and math.isfinite(float(v)) and float(v) > 0):
            p.add(f"{where}.seconds", "a positive delay in seconds", v)
        else:
            object.__setattr__(self, "seconds", float(v))

    def times(self) -> list:
        return []

    def steps(self, dt: float) -> int:
        return whole_steps(self.seconds, dt, "delay.seconds")

    def describe(self) -> str:
        return f"neighbour data delayed by {self.seconds:g} s (leader data undelayed)"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "seconds": self.seconds}


@dataclass(frozen=True)
class ActuatorFault(_Fault, _Span):
    """On ``[start, end)`` drone ``drone`` (1-based) applies ``effectiveness * sat(U)`` on ``axis``."""

    drone: int
    axis: str
    effectiveness: float
    start: float = 0.0
    end: float | None = None
    kind = "actuator"

    def _check(self, p: ProblemList, where: str) -> None:
        if not (_is_int(self.drone) and self.drone >= 1):
            p.add(f"{where}.drone", "a drone number (an integer from 1)", self.drone)
        if self.axis not in AXES:
            p.add(f"{where}.axis", "one of " + ", ".join(map(repr, AXES)), self.axis)
        e = self.effectiveness
        if not (_is_num(e) and 0.0 <= float(e) <= 1.0):
            p.add(f"{where}.effectiveness", "a number in [0, 1] (the share of the torque still applied)", e)
        else:
            object.__setattr__(self, "effectiveness", float(e))
        self._check_span(p, where)

    def describe(self) -> str:
        span = f"from {self.start:g} s" + (f" to {self.end:g} s" if self.end is not None else "")
        return f"drone {self.drone} {self.axis} actuator at {self.effectiveness:g} effectiveness {span}"

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "drone": self.drone, "axis": self.axis, "effectiveness": self.effectiveness,
             "start": self.start}
        if self.end is not None:
            d["end"] = self.end
        return d


@dataclass(frozen=True)
class Noise(_Fault):
    """Gaussian measurement noise: ``attitude_std`` (rad) and ``rate_std`` (rad/s), seeded by ``seed``."""

    attitude_std: float = 0.0
    rate_std: float = 0.0
    seed: int = 0
    kind = "noise"

    def _check(self, p: ProblemList, where: str) -> None:
        for name, unit in (("attitude_std", "rad"), ("rate_std", "rad/s")):
            v = getattr(self, name)
            if not (_is_num(v) and math.isfinite(float(v)) and float(v) >= 0):
                p.add(f"{where}.{name}", f"a standard deviation >= 0 ({unit})", v)
            else:
                object.__setattr__(self, name, float(v))
        if not (_is_int(self.seed) and 0 <= self.seed < 2 ** 31):
            p.add(f"{where}.seed", "an integer in [0, 2^31)", self.seed)
        if self.attitude_std == 0 and self.rate_std == 0:
            p.add(where, "attitude_std or rate_std > 0 (a noise fault without noise)", Text("both 0"))

    def times(self) -> list:
        return []

    def describe(self) -> str:
        return (f"measurement noise σ_Θ = {self.attitude_std:g} rad, σ_Ω = {self.rate_std:g} rad/s "
                f"(seed {self.seed})")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "attitude_std": self.attitude_std, "rate_std": self.rate_std, "seed": self.seed}


_CLASSES = {"link_loss": LinkLoss, "switch": Switch, "delay": Delay, "actuator": ActuatorFault, "noise": Noise}
_KEYS = {
    "link_loss": {"kind", "edge", "start", "end"},
    "switch": {"kind", "at", "edges"},
    "delay": {"kind", "seconds"},
    "actuator": {"kind", "drone", "axis", "effectiveness", "start", "end"},
    "noise": {"kind", "attitude_std", "rate_std", "seed"},
}
_REQUIRED = {"link_loss": {"edge", "start"}, "switch": {"at", "edges"}, "delay": {"seconds"},
             "actuator": {"drone", "axis", "effectiveness"}, "noise": set()}
_FAULT_TYPES = tuple(_CLASSES.values())


def parse(entries, p: ProblemList, where: str = "faults", *, topology=None, horizon: float = math.inf,
          dt: float | None = None, method: str | None = None) -> tuple:
    """Faults from the ``[[faults]]`` tables of a TOML document; problems are added to ``p``.

    Checks each table's ``kind``, its keys (unknown and missing ones) and its fields' types
    and ranges; with ``topology`` also what :func:`check` checks (drones, edges, the horizon,
    the step), on every field that is valid, so one pass reports everything. Returns the
    faults without problems.
    """
    if not isinstance(entries, list):
        p.add(where, "an array of tables ([[faults]], one per fault)", Text(type(entries).__name__))
        return ()
    valid, every = [], []
    for k, e in enumerate(entries):
        w = f"{where}[{k + 1}]"
        if not isinstance(e, dict):
            p.add(w, "a table {kind = ..., ...}", e)
            continue
        kind = e.get("kind")
        if not isinstance(kind, str) or kind not in _CLASSES:
            p.add(f"{w}.kind", KINDS.expected(), kind)
            continue
        before = len(p.items)
        for key in e:
            if key not in _KEYS[kind]:
                p.add(f"{w}.{key}", f"one of the keys of a {kind} fault: " + ", ".join(sorted(_KEYS[kind])),
                      Text(f"unknown key {key!r}"))
        missing = sorted(_REQUIRED[kind] - set(e))
        for key in missing:
            p.add(f"{w}.{key}", f"a value (required for a {kind} fault)", Text("nothing"))
        if missing:
            continue
        cls = _CLASSES[kind]
        obj = object.__new__(cls)
        for f_ in cls.__dataclass_fields__.values():
            v = e.get(f_.name, f_.default)
            if f_.name == "edge" and isinstance(v, list):
                v = tuple(v)
            if f_.name == "edges" and isinstance(v, list):
                v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
            object.__setattr__(obj, f_.name, v)
        obj._check(p, w)
        every.append((k, obj))
        if len(p.items) == before:
            valid.append((k, obj))
    if topology is not None:
        _cross_check(every, topology, horizon, dt, method, p, where)
    return tuple(obj for _, obj in valid)


def whole_steps(t: float, dt: float, where: str) -> int:
    """``t / dt`` when ``t`` is a whole number of steps, else :class:`ScenarioError`."""
    k = int(round(t / dt))
    if not math.isclose(k * dt, t, rel_tol=1e-9, abs_tol=1e-12):
        raise ScenarioError(f"{where}: expected a whole number of steps of dt = {dt:g} s "
                            f"(e.g. {k * dt:g} s), received {t!r}")
    return k


def check(faults: Sequence, topology, horizon: float, dt: float | None, method: str | None,
          p: ProblemList, where: str = "faults") -> None:
    """What the faults must satisfy against the scenario; problems are added to ``p``.

    Drone numbers within ``1..N``; link-loss edges that exist in the graph or in a switched-to
    graph; times within ``[0, horizon)`` (ends within ``(start, horizon]``) and whole numbers of
    steps of ``dt``; at most one delay and one noise fault, and a delay shorter than the
    horizon; a fixed-step method.
    """
    every = []
    for k, f in enumerate(faults):
        if not isinstance(f, _FAULT_TYPES):
            p.add(f"{where}[{k + 1}]", "a fault (LinkLoss, Switch, Delay, ActuatorFault or Noise)",
                  Text(type(f).__name__))
        else:
            every.append((k, f))
    _cross_check(every, topology, horizon, dt, method, p, where)


def _valid_edge(e) -> bool:
    return (isinstance(e, tuple) and len(e) >= 2 and all(_is_int(v) for v in e[:2])
            and (len(e) < 3 or _is_num(e[2])))


def _cross_check(every, topology, horizon, dt, method, p: ProblemList, where: str) -> None:
    """:func:`check` on ``[(index, fault)]``, each test made only on fields of the right type."""
    n = topology.n
    union_A = topology.adjacency > 0
    union_b = topology.pinning > 0
    for k, f in every:
        if isinstance(f, Switch) and isinstance(f.edges, tuple):
            ok = True
            for j, e in enumerate(f.edges):
                if _valid_edge(e) and (e[0] > n or e[1] > n):
                    p.add(f"{where}[{k + 1}].edges[{j}]", f"drone numbers between 1 and N = {n} (leader = 0)",
                          list(e[:2]))
                ok = ok and _valid_edge(e) and e[0] <= n and e[1] <= n and e[0] != e[1]
            if ok:
                A, b = Switch.matrices(f, n)
                union_A |= A > 0
                union_b |= b > 0
    counts: dict = {}
    for k, f in every:
        w = f"{where}[{k + 1}]"
        counts[f.kind] = counts.get(f.kind, 0) + 1
        if isinstance(f, LinkLoss) and _valid_edge(f.edge):
            s, t = f.edge[:2]
            if s > n or t > n:
                p.add(f"{w}.edge", f"drone numbers between 1 and N = {n} (leader = 0)", list(f.edge))
            elif s != t and t >= 1 and s >= 0 and not (union_b[t - 1] if s == 0 else union_A[t - 1, s - 1]):
                p.add(f"{w}.edge", "an edge of the graph (or of a switched-to graph): "
                      + ", ".join(("leader" if a == 0 else str(a)) + f"→{b}" for a, b, _ in topology.edges),
                      Text(f"{'leader' if s == 0 else s}→{t}, which is not in it"))
        if isinstance(f, ActuatorFault) and _is_int(f.drone) and f.drone > n:
            p.add(f"{w}.drone", f"a drone number between 1 and N = {n}", f.drone)
        names = {"LinkLoss": ("start", "end"), "ActuatorFault": ("start", "end"), "Switch": ("at",)}
        for name in names.get(type(f).__name__, ()):
            v = getattr(f, name)
            if not (_is_num(v) and math.isfinite(float(v)) and v >= 0):
                continue
            last = name == "end"
            if (v > horizon) if last else (v >= horizon):
                p.add(f"{w}.{name}", f"a time in [0, {horizon:g}{']' if last else ')'} s (the horizon)", v)
            elif dt is not None:
                try:
                    whole_steps(float(v), dt, f"{w}.{name}")
                except ScenarioError as exc:
                    p.extend(exc)
        if isinstance(f, Delay) and _is_num(f.seconds) and math.isfinite(float(f.seconds)) and f.seconds > 0:
            if f.seconds >= horizon:
                p.add(f"{w}.seconds", f"a delay shorter than the horizon ({horizon:g} s)", f.seconds)
            elif dt is not None:
                try:
                    whole_steps(float(f.seconds), dt, f"{w}.seconds")
                except ScenarioError as exc:
                    p.extend(exc)
    for kind in ("delay", "noise"):
        if counts.get(kind, 0) > 1:
            p.note(f"{where}: expected at most one {kind} fault, received {counts[kind]}")
    if every and method is not None and method == "cvodes":
        p.add("simulation.method", "a fixed-step method ('rk4' or 'euler') for a scenario with [[faults]] "
              "(faults switch at step boundaries, delays and noise live in the fixed step)", method)


def to_toml(faults: Sequence, value) -> list[str]:
    """TOML lines of ``[[faults]]`` tables (``value`` writes one TOML value)."""
    lines = []
    for f in faults:
        lines += ["", "[[faults]]"]
        for k, v in f.to_dict().items():
            lines.append(f"{k} = {value(v)}")
    return lines


# ---------------------------------------------------------------------- the schedule
@dataclass(frozen=True, eq=False)
class Mode:
    """A time interval over which every fault quantity is constant.

    ``start``/``end`` (s; ``end = inf`` for the last); ``adjacency``/``pinning``: the
    communication graph in force (link losses applied); ``intended``: the adjacency of the
    graph without link losses (the ``[graph]`` or the last switch), on which the consistency
    error is measured; ``effectiveness`` (N, 3); ``unreachable``/``isolated``: 0-based drones
    the leader cannot reach / that receive from nobody and are not pinned.
    """

    start: float
    end: float
    adjacency: np.ndarray
    pinning: np.ndarray
    intended: np.ndarray
    effectiveness: np.ndarray
    unreachable: tuple
    isolated: tuple

    @property
    def in_degree(self) -> np.ndarray:
        return self.adjacency.sum(axis=1)

    def same(self, other: "Mode") -> bool:
        return all(np.array_equal(getattr(self, k), getattr(other, k))
                   for k in ("adjacency", "pinning", "intended", "effectiveness"))


class FaultSchedule:
    """The faults of a run as a sequence of :class:`Mode` (and the delay and noise, which last the run).

    Parameters
    ----------
    faults : sequence of faults
        Validated fault objects.
    topology : Topology
        The scenario's graph (in force until the first switch).

    Attributes
    ----------
    faults : tuple
    modes : tuple of Mode
        In time order, the first from 0, consecutive identical ones merged.
    delay : Delay or None
    noise : Noise or None
    union : ndarray (N, N)
        ``True`` where ``a_ij > 0`` in some mode: the sparsity the coupling is built on.
    union_intended : ndarray (N, N)
        The same for the intended graphs (consistency error).
    """

    def __init__(self, faults: Sequence, topology):
        from .graph import _unreachable_from_leader   # the same reachability test as Assumption 4

        self.faults = tuple(faults)
        self.topology = topology
        n = topology.n
        p = ProblemList("faults")
        check(self.faults, topology, math.inf, None, None, p)
        p.raise_if_any(ScenarioError)
        self.delay = next((f for f in self.faults if isinstance(f, Delay)), None)
        self.noise = next((f for f in self.faults if isinstance(f, Noise)), None)
        switches = sorted((f for f in self.faults if isinstance(f, Switch)), key=lambda f: f.at)
        times = sorted({0.0} | {t for f in self.faults for t in f.times()})
        modes: list[Mode] = []
        for k, t in enumerate(times):
            end = times[k + 1] if k + 1 < len(times) else math.inf
            A, b = topology.adjacency.copy(), topology.pinning.copy()
            for s in switches:
                if s.active(t):
                    A, b = s.matrices(n)
            intended = A.copy()
            for f in self.faults:
                if isinstance(f, LinkLoss) and f.active(t):
                    src, dst = f.edge
                    if src == 0:
                        b[dst - 1] = 0.0
                    else:
                        A[dst - 1, src - 1] = 0.0
            eff = np.ones((n, 3))
            for f in self.faults:
                if isinstance(f, ActuatorFault) and f.active(t):
                    eff[f.drone - 1, AXES.index(f.axis)] *= f.effectiveness
            A, b = A + 0.0, b + 0.0
            unreachable = tuple(_unreachable_from_leader(A, b))
            isolated = tuple(i for i in unreachable if not np.any(A[i] > 0) and b[i] == 0)
            mode = Mode(t, end, A, b, intended, eff, unreachable, isolated)
            if modes and modes[-1].same(mode):
                prev = modes[-1]
                modes[-1] = Mode(prev.start, end, prev.adjacency, prev.pinning, prev.intended,
                                 prev.effectiveness, prev.unreachable, prev.isolated)
            else:
                modes.append(mode)
        self.modes = tuple(modes)
        self.union = np.any([m.adjacency > 0 for m in modes], axis=0)
        self.union_intended = np.any([m.intended > 0 for m in modes], axis=0)
        for m in self.modes:
            for arr in (m.adjacency, m.pinning, m.intended, m.effectiveness):
                arr.setflags(write=False)

    @property
    def n(self) -> int:
        return self.topology.n

    @property
    def union_is_acyclic(self) -> bool:
        from .graph import Topology

        # a Topology only to reuse its cycle test: pin every drone so Assumption 4 holds
        return Topology(self.union.astype(float), np.ones(self.n)).is_acyclic

    def unreachable(self, horizon: float | None = None) -> list[dict]:
        """Intervals with followers the leader cannot reach: ``[{start, end, drones, isolated}]`` (1-based drones)."""
        out = []
        for m in self.modes:
            if horizon is not None and m.start >= horizon:
                break
            if m.unreachable:
                end = m.end if horizon is None else min(m.end, horizon)
                out.append({"start": m.start, "end": None if math.isinf(end) else end,
                            "drones": [i + 1 for i in m.unreachable], "isolated": [i + 1 for i in m.isolated]})
        return out

    def warn_unreachable(self, horizon: float | None = None, isolated: str = "attitude hold") -> None:
        """Issue one :class:`UnreachableWarning` naming the drones and times (if any), at the caller's line."""
        from .stability import _outside_symform

        rows = self.unreachable(horizon)
        if rows:
            warnings.warn(describe_unreachable(rows, isolated) + "; the run continues for every drone",
                          UnreachableWarning, stacklevel=_outside_symform())

    def mode_steps(self, dt: float) -> list[int]:
        """The first step of each mode (validated: whole numbers of steps of ``dt``)."""
        return [whole_steps(m.start, dt, f"fault time {m.start:g} s") for m in self.modes]

    def describe(self) -> list[str]:
        return [f.describe() for f in self.faults]


def describe_unreachable(rows: list[dict], isolated: str = "attitude hold") -> str:
    """One sentence for :meth:`FaultSchedule.unreachable` rows; ``isolated``: what a drone that
    receives from nobody does (the continuous model holds its attitude)."""
    parts = []
    for r in rows:
        span = f"{r['start']:g} s to " + ("the end" if r["end"] is None else f"{r['end']:g} s")
        s = f"follower(s) {', '.join(map(str, r['drones']))} unreachable from the leader from {span}"
        if r["isolated"]:
            s += f" ({', '.join(map(str, r['isolated']))} receiving from nobody: {isolated})"
        parts.append(s)
    return "; ".join(parts)


# ---------------------------------------------------------------------- noise
#: The prime modulus of the noise hash: every product of two residues stays below 2^53.
NOISE_MODULUS = 67108859.0                     # 2^26 - 5
_MIX = (11.0, 7919.0, 104729.0, 1299709.0)                       # the four rounds of the first draw
_MORE = (15485863.0, 32452843.0, 49979687.0, 3.0, 5.0)           # one round per further draw


def uniform(k, lanes, seed: int, draws: int = 6, fmod=ca.fmod) -> list:
    """``draws`` uniform samples in (0, 1) of step ``k`` for each of ``lanes``: a counter-based hash.

    ``k`` (an integer-valued double, CasADi or NumPy), ``lanes`` (integer-valued doubles, one
    per independent stream: the drones), ``seed`` (an int). Per (step, lane) a chain of exact
    integer operations in doubles modulo the prime :data:`NOISE_MODULUS` ``M``: mix in ``k``,
    the lane and the seed, then four rounds of ``y = (y^2 + c) mod M; y = (48271 y + k + lane) mod M``
    give the first draw and one more round each further draw, ``u = (y + 1/2) / M``. Every
    intermediate is an integer below 2^53, so any backend (the CasADi VM, the generated C,
    NumPy) computes the same integers. ``fmod`` is ``casadi.fmod`` or ``numpy.fmod``.
    Returns a list of ``draws`` arrays shaped like ``lanes``.
    """
    m = NOISE_MODULUS
    s = float(int(seed) % int(m))
    x = fmod(k, m)
    y = fmod(x * 48271.0 + lanes * 69621.0 + (s * 40692.0 + 12345.0), m)
    out = []
    for r, c in enumerate(_MIX + _MORE[:draws - 1]):
        y = fmod(y * y + c, m)
        y = fmod(y * 48271.0 + x + lanes, m)
        if r >= len(_MIX) - 1:                 # after the first four rounds, every round is a draw
            out.append((y + 0.5) / m)
    return out


def gaussian(k, n: int, seed: int, lib=ca):
    """Standard normal samples of step ``k``, shape (6, n): drone i's ``[attitude(3); rates(3)]``.

    Box-Muller on the six draws of :func:`uniform` (lane = drone): draws ``2 q`` and ``2 q + 1``
    give channels ``2 q`` (``r cos``) and ``2 q + 1`` (``r sin``), ``r = sqrt(-2 log u)``. ``lib`` is
    ``casadi`` or ``numpy`` (then ``k`` may be an array of steps, and the result has shape
    (len(k), 6, n)).
    """
    lanes = np.arange(n, dtype=float)
    if lib is ca:
        u = uniform(k, ca.DM(lanes).T, seed)                      # six 1 x n rows
        rows = []
        for q in range(3):
            r = ca.sqrt(-2.0 * ca.log(u[2 * q]))
            a = (2.0 * math.pi) * u[2 * q + 1]
            rows += [r * ca.cos(a), r * ca.sin(a)]
        return ca.vertcat(*rows)
    kk = np.asarray(k, dtype=float)[..., None]
    u = uniform(kk, lanes, seed, fmod=np.fmod)                   # six (..., n)
    rows = []
    for q in range(3):
        r = np.sqrt(-2.0 * np.log(u[2 * q]))
        a = (2.0 * math.pi) * u[2 * q + 1]
        rows += [r * np.cos(a), r * np.sin(a)]
    return np.stack(rows, axis=-2)


def noise_samples(noise: Noise, steps, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The attitude and rate noise of ``steps`` (NumPy, for checks): each shape (len(steps), N, 3).

    The same integers as the simulation's hash; the Box-Muller transcendental functions are
    NumPy's, which may differ from the C library's in the last bit.
    """
    z = gaussian(np.asarray(steps, dtype=float), n, noise.seed, lib=np)      # (s, 6, n)
    z = np.swapaxes(z, 1, 2)                                                   # (s, n, 6)
    return noise.attitude_std * z[..., :3], noise.rate_std * z[..., 3:]


# ---------------------------------------------------------------------- the per-drone kernel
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
    from . import model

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


def _packed(schedule: FaultSchedule) -> tuple[list[np.ndarray], dict]:
    """Every mode's per-step quantities as one vector, and where each quantity sits in it."""
    n = schedule.n
    ui, uj = _nz(schedule.union)
    vi, vj = _nz(schedule.union_intended)
    vals = []
    for m in schedule.modes:
        iso = np.zeros(n)
        iso[list(m.isolated)] = 1.0
        vals.append(np.concatenate([m.adjacency[ui, uj], m.intended[vi, vj], m.in_degree, m.pinning, iso,
                                    m.effectiveness.T.ravel(order="F")]))
    a, b = len(ui), len(vi)
    where = {"w": slice(0, a), "w_int": slice(a, a + b)}
    o = a + b
    for name in ("deg", "b", "iso"):
        where[name] = slice(o, o + n)
        o += n
    where["eff"] = slice(o, o + 3 * n)
    return vals, where


def _select(kk, starts, pieces):
    """``pieces[m]`` for the last ``m`` with ``kk >= starts[m]`` (``pieces[0]`` before): exact selection."""
    v = ca.MX(ca.DM(pieces[0]))
    for s, piece in zip(starts[1:], pieces[1:]):
        v = ca.if_else(kk >= s, ca.DM(piece), v)
    return v


def _unpack(v, iso_prev, where: dict, n: int) -> dict:
    out = {"w": v[where["w"]], "w_int": v[where["w_int"]]}
    for name in ("deg", "b", "iso"):
        out[name] = ca.reshape(v[where[name]], 1, n)
    out["eff"] = ca.reshape(v[where["eff"]], 3, n)
    out["iso_prev"] = ca.reshape(iso_prev, 1, n)
    return out


def step_values(schedule: FaultSchedule, k, dt: float) -> dict:
    """The fault quantities of step ``k`` (CasADi MX), selected exactly by ``if_else`` on ``k``.

    Returns ``w`` (the communication weights on the union's nonzeros, column-major order),
    ``w_int`` (intended weights on ``union_intended``'s nonzeros), ``deg``, ``b``, ``iso``
    (each 1 x N), ``iso_prev`` (``iso`` of step ``k - 1``; 0 before the run) and ``eff`` (3 x N).
    """
    vals, where = _packed(schedule)
    starts = schedule.mode_steps(dt)
    v = _select(k, starts, vals)
    iso = [x[where["iso"]] for x in vals]
    iso_prev = ca.if_else(k >= 1, _select(k - 1, starts, iso), ca.DM.zeros(schedule.n))
    return _unpack(v, iso_prev, where, schedule.n)


def step_values_at_time(schedule: FaultSchedule, t) -> dict:
    """As :func:`step_values`, selected by the time ``t`` (s) instead of the step."""
    vals, where = _packed(schedule)
    v = _select(t, [m.start for m in schedule.modes], vals)
    return _unpack(v, ca.DM.zeros(schedule.n), where, schedule.n)


def start_values(schedule: FaultSchedule) -> dict:
    """As :func:`step_values` at step 0 (the first mode), without needing the step size."""
    vals, where = _packed(schedule)
    return _unpack(ca.MX(ca.DM(vals[0])), ca.DM.zeros(schedule.n), where, schedule.n)


def step_noise(schedule: FaultSchedule, k, n: int):
    """The measurement noise of step ``k``, ``[attitude; rates]`` per drone (MX 6 x N), or ``None``."""
    nz = schedule.noise
    if nz is None:
        return None
    z = gaussian(k, n, nz.seed)
    scale = ca.DM([nz.attitude_std] * 3 + [nz.rate_std] * 3)
    return z * ca.repmat(scale, 1, n)


def _nz(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of ``mask``'s nonzeros in CasADi's column-major order."""
    r, c = np.nonzero(mask)
    order = np.lexsort((r, c))
    return r[order], c[order]


def weight_matrix(mask: np.ndarray, w) -> ca.MX:
    """An N x N MX with the sparsity of ``mask`` and nonzeros ``w`` (column-major order, as :func:`_nz`)."""
    r, c = _nz(mask)
    sp = ca.Sparsity.triplet(mask.shape[0], mask.shape[1], r.tolist(), c.tolist())
    if len(r) == 0:
        return ca.MX(sp)
    return ca.MX(sp, w)


def schedule_summary(schedule: FaultSchedule, horizon: float | None = None) -> dict:
    """JSON-ready description of the faults and the unreachable followers (stored in results)."""
    return {"faults": [f.to_dict() for f in schedule.faults],
            "unreachable": schedule.unreachable(horizon)}


def from_dicts(entries: list[dict]) -> tuple:
    """Faults from plain dictionaries (as :meth:`to_dict` writes them), validated."""
    p = ProblemList("faults")
    out = parse(list(entries), p)
    p.raise_if_any(ScenarioError)
    return out

