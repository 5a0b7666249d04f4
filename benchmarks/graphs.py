"""The graph family of the benchmarks: sparse, acyclic, bounded depth.

``N = 4`` is the paper's graph (leader→1, 1→2, 1→3, 2→3, 2→4, 3→4). For larger N,
:func:`sparse_dag` puts the drones on four levels, like the paper's graph (longest
follower path 3): level 0 holds ``max(1, N // 32)`` drones pinned to the leader; every
other drone receives from 1 to 3 drones of lower levels, one of them on the level just
below (so the depth is exactly 3). The exact ``Omega_id'`` mode is then solved level by
level in symform and drone by drone in topological order in the baselines: the same
closed loop, and a cost per drone that does not grow with N.
"""
from __future__ import annotations

import numpy as np

from symform import graph

LEVELS = 4


def sparse_dag(n: int, seed: int = 0) -> graph.Topology:
    """The benchmark graph with ``n`` followers (the paper's for ``n = 4``)."""
    if n == 4:
        return graph.paper_default()
    rng = np.random.default_rng(seed)
    p = max(1, n // 32)
    rest = np.array_split(np.arange(p, n), LEVELS - 1)
    levels = [np.arange(p)] + list(rest)
    edges = [(0, int(i) + 1) for i in levels[0]]
    for lev in range(1, LEVELS):
        lower = np.concatenate(levels[:lev])
        for i in levels[lev]:
            k = int(rng.integers(1, 4))                     # 1..3 in-neighbours
            first = int(rng.choice(levels[lev - 1]))
            others = rng.choice(lower, size=min(k - 1, len(lower)), replace=False).tolist()
            src = sorted({first, *map(int, others)})
            edges += [(j + 1, int(i) + 1) for j in src]
    return graph.from_edges(edges, n, name=f"sparse-dag({n}, depth {LEVELS - 1}, seed {seed})")
