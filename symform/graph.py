"""Communication topology of the formation (paper, "Communication within the drone formation").

Convention (the paper's): ``a_ij > 0`` when follower *i* **receives** from follower *j*;
``b_i0 > 0`` when follower *i* receives the virtual leader (node 0). Drones are numbered
from 1 in everything a user sees (labels, errors, reports) and from 0 in arrays.

    L = C - A,   C = diag(c_1..c_N),   c_i = sum_j a_ij        (paper: Laplacian)
    B = diag(b_10..b_N0)                                        (paper: pinning matrix)

The law uses ``c_i + b_i0`` (the paper's ``sum_j a_ij + b_i0``), available as
:attr:`Topology.gain_sum`. Assumption 4 (a directed spanning tree rooted at the leader)
is checked by reachability from the leader, and makes ``L + B`` nonsingular; the
tracking bound divides by ``sigma_min((L + B) (x) I_3) = sigma_min(L + B)``.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from .errors import GraphError, ProblemList, real_array

__all__ = ["Topology", "from_edges", "chain", "ring", "star", "complete", "paper_default"]


def _fmt_drones(idx: Iterable[int]) -> str:
    return ", ".join(str(i + 1) for i in idx)


@dataclass(frozen=True, eq=False)
class Topology:
    """A directed communication graph of N followers with leader pinning.

    Parameters
    ----------
    adjacency : array_like, shape (N, N)
        ``adjacency[i, j] = a_ij >= 0``; positive when drone i+1 receives from drone j+1.
    pinning : array_like, shape (N,)
        ``pinning[i] = b_i0 >= 0``; positive when drone i+1 receives the leader.
    name : str
        A short description used in reports.

    Raises
    ------
    GraphError
        Listing every problem found: non-numeric (strings, booleans, ragged lists, complex) or
        wrongly shaped matrices, negative or non-finite weights, self-loops, a name that is not
        a string, and followers the leader cannot reach (Assumption 4).
    """

    adjacency: np.ndarray
    pinning: np.ndarray
    name: str = "custom"
    # init=False: dataclasses.replace() must not hand a copy the original's cached results
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        problems = ProblemList("topology")
        A, why_a = real_array(self.adjacency)
        b, why_b = real_array(self.pinning)
        if A is None:
            problems.add("adjacency", f"a numeric N x N matrix of weights a_ij >= 0, {why_a}", self.adjacency)
        elif A.ndim != 2 or A.shape[0] != A.shape[1]:
            problems.note(f"adjacency: expected a square N x N matrix (one row per follower), "
                          f"received shape {A.shape}")
            A = None
        elif A.shape[0] == 0:
            problems.note("adjacency: expected at least one follower, received a 0 x 0 adjacency")
            A = None
        if b is None:
            problems.add("pinning", f"a numeric vector of N weights b_i0 >= 0, {why_b}", self.pinning)
        elif b.ndim != 1 or (A is not None and b.shape[0] != A.shape[0]):
            length = f"length N = {A.shape[0]}" if A is not None else "length N"
            problems.note(f"pinning: expected a vector of {length} (one b_i0 per follower), "
                          f"received shape {b.shape}")
            b = None
        if not isinstance(self.name, str):
            problems.add("name", "a string", self.name)
        if A is None or b is None:
            problems.raise_if_any(GraphError)
        n = A.shape[0]
        off = ~np.eye(n, dtype=bool)      # diagonal entries are reported once, as self-loops, below
        for i, j in zip(*np.nonzero(~np.isfinite(A) & off)):
            problems.add(f"a_{i + 1}{j + 1} (adjacency[{i}, {j}])", "a finite weight", A[i, j])
        for i in np.nonzero(~np.isfinite(b))[0]:
            problems.add(f"b_{i + 1}0 (pinning[{i}])", "a finite weight", b[i])
        for i, j in zip(*np.nonzero(np.isfinite(A) & (A < 0) & off)):
            problems.add(f"a_{i + 1}{j + 1} (adjacency[{i}, {j}])", "a weight >= 0", A[i, j])
        for i in np.nonzero(np.isfinite(b) & (b < 0))[0]:
            problems.add(f"b_{i + 1}0 (pinning[{i}])", "a weight >= 0", b[i])
        for i in range(n):
            if A[i, i] != 0:
                problems.add(f"a_{i + 1}{i + 1} (adjacency[{i}, {i}])",
                             "0 (no self-loops: a drone does not receive from itself)", A[i, i])
        if not problems:
            unreachable = unreachable_from_leader(A, b)
            if unreachable:
                isolated = [i for i in unreachable if not np.any(A[i] > 0) and b[i] == 0]
                msg = (f"Assumption 4 fails: the leader has no directed path to follower(s) "
                       f"{_fmt_drones(unreachable)}, so the augmented graph has no spanning tree "
                       f"rooted at the leader and L + B is singular")
                if isolated:
                    msg += f"; follower(s) {_fmt_drones(isolated)} receive from nobody (isolated)"
                msg += ". Add a pinning weight b_i0 > 0 or an edge from a reachable drone."
                problems.note(msg)
        problems.raise_if_any(GraphError)
        A, b = A + 0.0, b + 0.0  # -0.0 -> 0.0: equal topologies must hash alike (__hash__ uses the bytes)
        A.setflags(write=False)
        b.setflags(write=False)
        object.__setattr__(self, "adjacency", A)
        object.__setattr__(self, "pinning", b)

    # ------------------------------------------------------------------ basic matrices
    @property
    def n(self) -> int:
        """Number of followers N."""
        return self.adjacency.shape[0]

    @property
    def in_degree(self) -> np.ndarray:
        """``c_i = sum_j a_ij``, shape (N,)."""
        return self.adjacency.sum(axis=1)

    @property
    def gain_sum(self) -> np.ndarray:
        """``c_i + b_i0 = sum_j a_ij + b_i0``, the coefficient of the law, shape (N,)."""
        return self.in_degree + self.pinning

    @property
    def laplacian(self) -> np.ndarray:
        """``L = C - A``, shape (N, N)."""
        return np.diag(self.in_degree) - self.adjacency

    @property
    def pinning_matrix(self) -> np.ndarray:
        """``B = diag(b_10, ..., b_N0)``, shape (N, N)."""
        return np.diag(self.pinning)

    @property
    def l_plus_b(self) -> np.ndarray:
        """``L + B``, shape (N, N)."""
        return self.laplacian + self.pinning_matrix

    @property
    def sigma_min(self) -> float:
        """Smallest singular value of ``(L + B) (x) I_3``.

        Equal to that of ``L + B`` (the singular values of a Kronecker product are the
        products of the factors' singular values, and those of ``I_3`` are 1).
        """
        if "sigma_min" not in self._cache:
            self._cache["sigma_min"] = float(np.linalg.svd(self.l_plus_b, compute_uv=False).min())
        return self._cache["sigma_min"]

    def in_neighbours(self, i: int) -> tuple[int, ...]:
        """Zero-based indices j with ``a_ij > 0``."""
        return tuple(int(j) for j in np.nonzero(self.adjacency[i] > 0)[0])

    @property
    def edges(self) -> tuple[tuple[int, int, float], ...]:
        """Edges as ``(source, target, weight)``, 1-based, leader = 0, information flows source -> target."""
        out = [(0, i + 1, float(self.pinning[i])) for i in range(self.n) if self.pinning[i] > 0]
        for i, j in zip(*np.nonzero(self.adjacency > 0)):
            out.append((int(j) + 1, int(i) + 1, float(self.adjacency[i, j])))
        return tuple(sorted(out, key=lambda e: (e[1], e[0])))

    # ------------------------------------------------------------------ structure
    @property
    def topological_order(self) -> tuple[int, ...] | None:
        """Followers ordered so that every drone comes after its in-neighbours, or ``None`` with cycles."""
        if "topo" not in self._cache:
            n = self.n
            indeg = np.count_nonzero(self.adjacency > 0, axis=1)
            ready = deque(i for i in range(n) if indeg[i] == 0)
            order = []
            while ready:
                j = ready.popleft()
                order.append(j)
                for i in np.nonzero(self.adjacency[:, j] > 0)[0]:
                    indeg[i] -= 1
                    if indeg[i] == 0:
                        ready.append(int(i))
            self._cache["topo"] = tuple(order) if len(order) == n else None
        return self._cache["topo"]

    @property
    def is_acyclic(self) -> bool:
        """True when the follower graph has no directed cycle."""
        return self.topological_order is not None

    @property
    def longest_path(self) -> int | None:
        """Number of edges of the longest follower-to-follower path (``None`` with cycles)."""
        order = self.topological_order
        if order is None:
            return None
        level = np.zeros(self.n, dtype=int)
        for i in order:
            nb = self.in_neighbours(i)
            if nb:
                level[i] = 1 + max(level[j] for j in nb)
        return int(level.max())

    def cycle(self) -> tuple[int, ...] | None:
        """One directed cycle as 1-based drone numbers in the direction information flows, or ``None``."""
        n = self.n
        colour = [0] * n  # 0 new, 1 on stack, 2 done
        parent = [-1] * n
        # information flows j -> i when a_ij > 0: successors of j are the i with a_ij > 0
        succ = [list(np.nonzero(self.adjacency[:, j] > 0)[0]) for j in range(n)]
        for s in range(n):
            if colour[s]:
                continue
            stack = [(s, iter(succ[s]))]
            colour[s] = 1
            while stack:
                v, it = stack[-1]
                nxt = next(it, None)
                if nxt is None:
                    colour[v] = 2
                    stack.pop()
                    continue
                w = int(nxt)
                if colour[w] == 0:
                    colour[w] = 1
                    parent[w] = v
                    stack.append((w, iter(succ[w])))
                elif colour[w] == 1:
                    cyc = [v]
                    while cyc[-1] != w:
                        cyc.append(parent[cyc[-1]])
                    return tuple(k + 1 for k in reversed(cyc))
        return None

    def with_adjacency(self, adjacency, pinning=None, name: str | None = None) -> "Topology":
        """A copy with other weights (validated again)."""
        return Topology(adjacency, self.pinning if pinning is None else pinning,
                        name=self.name if name is None else name)

    def describe(self) -> str:
        """One line per edge, for reports."""
        parts = []
        for s, t, w in self.edges:
            src = "leader" if s == 0 else str(s)
            parts.append(f"{src}→{t}" + ("" if w == 1.0 else f" (w={w:g})"))
        return ", ".join(parts)

    def __repr__(self) -> str:
        return f"Topology(name={self.name!r}, n={self.n}, edges=[{self.describe()}])"

    def __eq__(self, other) -> bool:
        return (isinstance(other, Topology) and np.array_equal(self.adjacency, other.adjacency)
                and np.array_equal(self.pinning, other.pinning))

    def __hash__(self) -> int:
        return hash((self.adjacency.tobytes(), self.pinning.tobytes()))


def unreachable_from_leader(A: np.ndarray, b: np.ndarray) -> list[int]:
    n = A.shape[0]
    seen = np.zeros(n, dtype=bool)
    queue = deque(int(i) for i in np.nonzero(b > 0)[0])
    for i in queue:
        seen[i] = True
    while queue:
        j = queue.popleft()
        for i in np.nonzero(A[:, j] > 0)[0]:
            if not seen[i]:
                seen[i] = True
                queue.append(int(i))
    return [int(i) for i in np.nonzero(~seen)[0]]


# ---------------------------------------------------------------------- factories
def from_edges(edges: Iterable[Sequence], n: int | None = None, *, name: str = "custom") -> Topology:
    """Build a topology from ``(source, target[, weight])`` edges, 1-based, leader = 0.

    Information flows from ``source`` to ``target``: ``(0, 1)`` pins drone 1 to the leader,
    ``(1, 2)`` means drone 2 receives from drone 1 (``a_21 = weight``).

    Parameters
    ----------
    edges : iterable of (int, int) or (int, int, float)
        Weights are positive finite numbers (default 1.0); each edge appears once; no self-loops.
    n : int, optional
        Number of followers; defaults to the largest drone number mentioned.
    name : str
        A short description used in reports.

    Returns
    -------
    Topology

    Raises
    ------
    GraphError
        Listing every bad edge (shape, drone numbers, weight, duplicate, self-loop), or what
        :class:`Topology` finds (Assumption 4).
    """
    problems = ProblemList("edge list")
    parsed = []
    if isinstance(edges, (str, bytes, dict)) or not hasattr(edges, "__iter__"):
        raise GraphError(f"invalid edge list: expected an iterable of (source, target) or "
                         f"(source, target, weight) edges, received {edges!r}")
    if n is not None and (isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer))):
        problems.add("n", "a positive integer (the number of followers) or None", n)
    for k, e in enumerate(edges):
        if isinstance(e, (str, bytes, dict)):
            problems.add(f"edge {k}", "(source, target) or (source, target, weight)", e)
            continue
        try:
            seq = tuple(e)
        except TypeError:
            problems.add(f"edge {k}", "(source, target) or (source, target, weight)", e)
            continue
        if len(seq) not in (2, 3):
            problems.add(f"edge {k}", "(source, target) or (source, target, weight)", e)
            continue
        s, t = seq[0], seq[1]
        w = seq[2] if len(seq) == 3 else 1.0
        ok = True
        for label, v, lo in (("source", s, 0), ("target", t, 1)):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < lo:
                problems.add(f"edge {k} {label}", f"an integer >= {lo} (leader = 0, drones from 1)", v)
                ok = False
        try:
            if isinstance(w, (bool, np.bool_, str, bytes)):
                raise TypeError
            w = float(w)
        except (TypeError, ValueError, OverflowError):
            problems.add(f"edge {k} weight", "a positive finite number", w)
            ok = False
        else:
            if not (np.isfinite(w) and w > 0):  # a listed edge with weight 0 would silently vanish
                problems.add(f"edge {k} weight", "a positive finite number", w)
                ok = False
        if ok and s == t:
            problems.add(f"edge {k}", f"source != target (no self-loops: a_{t}{t} must be 0)", f"{s}→{t}")
            ok = False
        if ok:
            parsed.append((int(s), int(t), w))
    problems.raise_if_any(GraphError)
    if n is None:
        n = max([max(s, t) for s, t, _ in parsed], default=0)
    if n < 1:
        raise GraphError(f"invalid edge list: expected at least one follower, received n = {n!r}")
    n = int(n)
    A = np.zeros((n, n))
    b = np.zeros(n)
    seen = set()
    for k, (s, t, w) in enumerate(parsed):
        if s > n or t > n:
            problems.add(f"edge {k}", f"drone numbers between 1 and n = {n}", (s, t))
            continue
        if (s, t) in seen:
            problems.add(f"edge {k}", "each edge once", f"duplicate {'leader' if s == 0 else s}→{t}")
        seen.add((s, t))
        if s == 0:
            b[t - 1] = w
        else:
            A[t - 1, s - 1] = w
    problems.raise_if_any(GraphError)
    return Topology(A, b, name=name)


def _count(name: str, n, least: int = 1) -> int:
    """Validate the size argument ``n`` of a factory."""
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < least:
        raise GraphError(f"invalid {name}: n: expected an integer >= {least} (the number of followers), "
                         f"received {n!r}")
    return int(n)


def chain(n: int, weight: float = 1.0) -> Topology:
    """leader → 1 → 2 → … → n."""
    n = _count("chain", n)
    return from_edges([(0, 1, weight)] + [(i, i + 1, weight) for i in range(1, n)], n, name=f"chain({n})")


def ring(n: int, weight: float = 1.0, pinned: Sequence[int] = (1,)) -> Topology:
    """Directed ring 1 → 2 → … → n → 1 with the leader pinned to ``pinned`` (1-based), n >= 2."""
    n = _count("ring", n, least=2)
    edges = [(0, p, weight) for p in pinned] + [(i, i % n + 1, weight) for i in range(1, n + 1)]
    return from_edges(edges, n, name=f"ring({n})")


def star(n: int, weight: float = 1.0) -> Topology:
    """Every follower pinned to the leader, no follower-to-follower links."""
    n = _count("star", n)
    return from_edges([(0, i, weight) for i in range(1, n + 1)], n, name=f"star({n})")


def complete(n: int, weight: float = 1.0, pinned: Sequence[int] = (1,)) -> Topology:
    """All-to-all follower links, the leader pinned to ``pinned`` (1-based)."""
    n = _count("complete", n)
    edges = [(0, p, weight) for p in pinned]
    edges += [(j, i, weight) for i in range(1, n + 1) for j in range(1, n + 1) if i != j]
    return from_edges(edges, n, name=f"complete({n})")


PAPER_EDGES = ((0, 1), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4))


def paper_default() -> Topology:
    """Our choice for the paper's scenario (the paper does not print its graph).

    leader→1, 1→2, 1→3, 2→3, 2→4, 3→4, unit weights: directed, acyclic, one pinned drone.
    """
    return from_edges(PAPER_EDGES, 4, name="paper-default (our choice: the paper does not print its graph)")
