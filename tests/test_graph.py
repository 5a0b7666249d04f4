"""Tests of symform.graph: the paper's L = C - A, B, c_i + b_i0, sigma_min, Assumption 4.

Expected matrices are built here by hand from edge lists with the paper's convention
(a_ij > 0 when drone i receives from drone j; information flows j -> i), and sigma_min is
recomputed independently as numpy's smallest singular value of kron(L + B, I_3).
"""
from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from symform import graph
from symform.errors import GraphError
from symform.graph import Topology

# SVD of a small, well-conditioned matrix is backward stable: the computed singular values
# are within ~ n * eps * ||M||_2 of the exact ones (n <= 18 here). Comparing two SVD
# computations (of M and of M (x) I_3) therefore agrees to ~1e-14 * ||M||; 1e-12 * ||M||
# leaves a margin of 100.
SVD_RTOL = 1e-12


# ---------------------------------------------------------------------- independent references
def hand_matrices(edges, n):
    """(A, b, L, B) from (source, target[, weight]) edges, 1-based, leader 0, built entry by entry."""
    A = np.zeros((n, n))
    b = np.zeros(n)
    for e in edges:
        s, t = e[0], e[1]
        w = e[2] if len(e) == 3 else 1.0
        if s == 0:
            b[t - 1] += w
        else:
            A[t - 1, s - 1] += w          # target t receives from source s: a_ts
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i == j:
                L[i, i] = sum(A[i, k] for k in range(n))   # c_i = sum_j a_ij
            else:
                L[i, j] = -A[i, j]
    B = np.zeros((n, n))
    for i in range(n):
        B[i, i] = b[i]
    return A, b, L, B


def kron_sigma_min(M):
    """Smallest singular value of M (x) I_3, computed on the 3N x 3N matrix itself."""
    return float(np.linalg.svd(np.kron(M, np.eye(3)), compute_uv=False).min())


def reachable_from_leader(A, b):
    """Followers reachable from the leader, by matrix powers of the 'receives from' relation.

    R = (I + [a_ij > 0])^(N-1) has R[i, j] > 0 iff there is a path j -> ... -> i of at most
    N - 1 edges; i is reachable iff some pinned drone j has R[i, j] > 0.
    """
    n = A.shape[0]
    step = np.eye(n, dtype=np.int64) + (A > 0).astype(np.int64)
    R = np.linalg.matrix_power(step, max(n - 1, 0))
    return (R[:, b > 0] > 0).any(axis=1)


def longest_path_by_powers(A):
    """Edges of the longest path of a DAG: the largest k with ([a_ij > 0])^k != 0."""
    M = (A > 0).astype(np.int64)
    k, P = 0, M.copy()
    while P.any():
        k += 1
        P = np.minimum(P @ M, 1)
    return k


# (name, factory call, edges typed from the factory's documented shape, N)
FACTORY_CASES = [
    ("chain4", lambda: graph.chain(4), [(0, 1), (1, 2), (2, 3), (3, 4)], 4),
    ("chain1", lambda: graph.chain(1), [(0, 1)], 1),
    ("ring4", lambda: graph.ring(4), [(0, 1), (1, 2), (2, 3), (3, 4), (4, 1)], 4),
    ("ring3_pins", lambda: graph.ring(3, weight=2.0, pinned=(1, 3)),
     [(0, 1, 2.0), (0, 3, 2.0), (1, 2, 2.0), (2, 3, 2.0), (3, 1, 2.0)], 3),
    ("star3", lambda: graph.star(3, weight=0.5), [(0, 1, 0.5), (0, 2, 0.5), (0, 3, 0.5)], 3),
    ("complete3", lambda: graph.complete(3),
     [(0, 1), (1, 2), (1, 3), (2, 1), (2, 3), (3, 1), (3, 2)], 3),
    # the graph the brief and the scenario notes fix for the paper: leader->1, 1->2, 1->3, 2->3, 2->4, 3->4
    ("paper", graph.paper_default, [(0, 1), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)], 4),
    ("weighted", lambda: graph.from_edges([(0, 1, 2.5), (1, 2, 0.5), (2, 3, 4.0), (0, 3, 0.25)]),
     [(0, 1, 2.5), (1, 2, 0.5), (2, 3, 4.0), (0, 3, 0.25)], 3),
]
FACTORY_IDS = [c[0] for c in FACTORY_CASES]


@pytest.mark.parametrize("name, make, edges, n", FACTORY_CASES, ids=FACTORY_IDS)
def test_matrices_match_hand_built(name, make, edges, n):
    topo = make()
    A, b, L, B = hand_matrices(edges, n)
    assert topo.n == n
    # exact: every entry is a sum of at most N user weights that are exact binary fractions
    np.testing.assert_array_equal(topo.adjacency, A)
    np.testing.assert_array_equal(topo.pinning, b)
    np.testing.assert_array_equal(topo.laplacian, L)
    np.testing.assert_array_equal(topo.pinning_matrix, B)
    np.testing.assert_array_equal(topo.l_plus_b, L + B)
    np.testing.assert_array_equal(topo.in_degree, A.sum(axis=1))
    np.testing.assert_array_equal(topo.gain_sum, np.diag(L) + b)     # c_i + b_i0
    # a Laplacian's rows sum to zero (exact for these binary-fraction weights)
    np.testing.assert_array_equal(topo.laplacian @ np.ones(n), np.zeros(n))


@pytest.mark.parametrize("name, make, edges, n", FACTORY_CASES, ids=FACTORY_IDS)
def test_sigma_min_is_that_of_the_kronecker_product(name, make, edges, n):
    topo = make()
    _, _, L, B = hand_matrices(edges, n)
    expected = kron_sigma_min(L + B)
    # tolerance: SVD_RTOL relative to ||L + B||_2 (see its comment)
    assert math.isclose(topo.sigma_min, expected, rel_tol=0, abs_tol=SVD_RTOL * np.linalg.norm(L + B, 2))
    assert topo.sigma_min > 0


@pytest.mark.parametrize("weight", [0.5, 1.0, 3.0])
def test_sigma_min_closed_forms(weight):
    # star: L + B = w I, every singular value is w
    assert math.isclose(graph.star(5, weight).sigma_min, weight, rel_tol=SVD_RTOL)
    # chain(2): L + B = w [[1, 0], [-1, 1]]; (L+B)^T (L+B) = w^2 [[2, -1], [-1, 1]] has eigenvalues
    # w^2 (3 -+ sqrt 5) / 2, so sigma_min = w sqrt((3 - sqrt 5) / 2) = w (sqrt 5 - 1) / 2
    assert math.isclose(graph.chain(2, weight).sigma_min, weight * (math.sqrt(5) - 1) / 2, rel_tol=SVD_RTOL)


def test_from_edges_direction_source_to_target():
    # (1, 2): drone 2 receives from drone 1, so a_21 (adjacency[1, 0]) is set and a_12 is not
    topo = graph.from_edges([(0, 1), (1, 2, 0.75)])
    assert topo.adjacency[1, 0] == 0.75
    assert topo.adjacency[0, 1] == 0.0
    assert topo.pinning.tolist() == [1.0, 0.0]
    assert topo.in_neighbours(1) == (0,)
    assert topo.in_neighbours(0) == ()


def test_from_edges_n_larger_than_mentioned_reports_isolated_follower():
    with pytest.raises(GraphError) as ei:
        graph.from_edges([(0, 1), (1, 2)], n=3)
    msg = str(ei.value)
    assert "follower(s) 3" in msg and "isolated" in msg


@pytest.mark.parametrize("name, make, edges, n", FACTORY_CASES, ids=FACTORY_IDS)
def test_edges_round_trip(name, make, edges, n):
    topo = make()
    typed = {(e[0], e[1], float(e[2]) if len(e) == 3 else 1.0) for e in edges}
    assert set(topo.edges) == typed
    assert len(topo.edges) == len(typed)
    assert graph.from_edges(topo.edges, topo.n) == topo


def test_paper_default_is_the_documented_graph():
    topo = graph.paper_default()
    assert set(topo.edges) == {(0, 1, 1.0), (1, 2, 1.0), (1, 3, 1.0), (2, 3, 1.0), (2, 4, 1.0), (3, 4, 1.0)}
    # in-neighbours, 0-based: 1 <- leader only, 2 <- 1, 3 <- 1, 2, 4 <- 2, 3
    assert [topo.in_neighbours(i) for i in range(4)] == [(), (0,), (0, 1), (1, 2)]
    assert topo.gain_sum.tolist() == [1.0, 1.0, 2.0, 2.0]
    assert topo.is_acyclic and topo.longest_path == 3 and topo.cycle() is None


# ---------------------------------------------------------------------- structure
def assert_topological(topo):
    order = topo.topological_order
    assert sorted(order) == list(range(topo.n))
    pos = {v: k for k, v in enumerate(order)}
    for i in range(topo.n):
        for j in range(topo.n):
            if topo.adjacency[i, j] > 0:      # information j -> i: j first
                assert pos[j] < pos[i], (order, i, j)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_chain_structure(n):
    topo = graph.chain(n)
    assert topo.topological_order == tuple(range(n))   # the only order of a chain
    assert topo.is_acyclic
    assert topo.longest_path == n - 1
    assert topo.cycle() is None


@pytest.mark.parametrize("n", [2, 3, 6])
def test_ring_structure(n):
    topo = graph.ring(n)
    assert topo.topological_order is None
    assert not topo.is_acyclic
    assert topo.longest_path is None
    cyc = topo.cycle()
    assert sorted(cyc) == list(range(1, n + 1))        # the ring's only cycle uses every drone
    for a, b in zip(cyc, cyc[1:] + cyc[:1]):           # each step is an edge a -> b (a_ba > 0)
        assert topo.adjacency[b - 1, a - 1] > 0


def test_cycle_in_a_larger_graph_is_a_real_cycle():
    # leader->1->2->3->4 plus 4->3 closes the cycle 3 -> 4 -> 3; 1, 2 are not on it
    topo = graph.from_edges([(0, 1), (1, 2), (2, 3), (3, 4), (4, 3)])
    cyc = topo.cycle()
    assert set(cyc) == {3, 4}
    for a, b in zip(cyc, cyc[1:] + cyc[:1]):
        assert topo.adjacency[b - 1, a - 1] > 0


def test_random_dags(rng):
    for trial in range(30):
        n = int(rng.integers(1, 8))
        perm = rng.permutation(n)                       # a hidden order: edges only go forward in it
        A = np.zeros((n, n))
        for a in range(n):
            for c in range(a + 1, n):
                if rng.random() < 0.4:
                    A[perm[c], perm[a]] = rng.uniform(0.1, 3.0)
        b = np.ones(n)                                  # pin everyone: Assumption 4 holds
        topo = Topology(A, b)
        assert topo.is_acyclic and topo.cycle() is None
        assert_topological(topo)
        assert topo.longest_path == longest_path_by_powers(A)


def test_star_and_complete_structure():
    assert graph.star(4).longest_path == 0 and graph.star(4).is_acyclic
    assert graph.complete(3).topological_order is None
    cyc = graph.complete(3).cycle()
    assert len(cyc) >= 2
    for a, b in zip(cyc, cyc[1:] + cyc[:1]):
        assert graph.complete(3).adjacency[b - 1, a - 1] > 0


# ---------------------------------------------------------------------- immutability, equality
def test_matrices_are_copies_and_read_only():
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = np.array([1.0, 0.0])
    topo = Topology(A, b)
    A[1, 0] = 5.0
    b[0] = 7.0
    assert topo.adjacency[1, 0] == 1.0 and topo.pinning[0] == 1.0
    with pytest.raises(ValueError):
        topo.adjacency[0, 0] = 1.0
    with pytest.raises(ValueError):
        topo.pinning[1] = 1.0


def test_equal_topologies_hash_alike_including_negative_zero():
    a = Topology([[0.0, -0.0], [1.0, 0.0]], [1.0, -0.0])
    b = Topology([[0.0, 0.0], [1.0, 0.0]], [1.0, 0.0])
    assert a == b
    assert hash(a) == hash(b)
    assert len({a, b}) == 1


def test_replace_does_not_reuse_cached_results():
    # sigma_min and the topological order are cached; a dataclasses.replace() copy with other
    # weights must compute its own (here chain(3) becomes the ring 1 -> 2 -> 3 -> 1)
    chain = graph.chain(3)
    assert chain.topological_order == (0, 1, 2) and chain.sigma_min > 0
    ring_adj = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    ring = dataclasses.replace(chain, adjacency=ring_adj)
    assert ring.topological_order is None
    _, _, L, B = hand_matrices([(0, 1), (1, 2), (2, 3), (3, 1)], 3)
    assert math.isclose(ring.sigma_min, kron_sigma_min(L + B), rel_tol=0,
                        abs_tol=SVD_RTOL * np.linalg.norm(L + B, 2))      # SVD_RTOL: see its comment
    assert not math.isclose(ring.sigma_min, chain.sigma_min, rel_tol=1e-3)


def test_with_adjacency_revalidates():
    topo = graph.chain(3)
    with pytest.raises(GraphError, match=r"follower\(s\) 2, 3"):
        topo.with_adjacency(np.zeros((3, 3)))


# ---------------------------------------------------------------------- errors
def test_graph_error_is_a_value_error():
    assert issubclass(GraphError, ValueError)


TOPOLOGY_ERRORS = [
    # (id, adjacency, pinning, every fragment the message must contain)
    ("non-square", np.zeros((2, 3)), [1, 0], ["square", "received shape (2, 3)"]),
    ("vector-adjacency", [1.0, 2.0], [1, 0], ["square", "received shape (2,)"]),
    ("non-numeric", "ab", [1], ["numeric", "'ab'"]),
    ("pinning-length", np.zeros((2, 2)), [1, 0, 0], ["pinning", "length N = 2", "received shape (3,)"]),
    ("pinning-2d", np.zeros((2, 2)), [[1, 0]], ["pinning", "length N = 2", "received shape (1, 2)"]),
    ("empty", np.zeros((0, 0)), [], ["at least one follower", "0 x 0"]),
    ("negative", [[0, -1.5], [1, 0]], [1, 0], ["a_12 (adjacency[0, 1])", "expected a weight >= 0", "-1.5"]),
    ("negative-pin", [[0, 0], [1, 0]], [1, -2], ["b_20 (pinning[1])", "expected a weight >= 0", "-2.0"]),
    ("nan", [[0, 0], [np.nan, 0]], [1, 0], ["a_21 (adjacency[1, 0])", "expected a finite weight", "nan"]),
    ("inf", [[0, np.inf], [1, 0]], [1, 0], ["a_12 (adjacency[0, 1])", "expected a finite weight", "inf"]),
    ("inf-pin", [[0, 0], [1, 0]], [np.inf, 0], ["b_10 (pinning[0])", "expected a finite weight", "inf"]),
    ("self-loop", [[2.0, 0], [1, 0]], [1, 0], ["a_11 (adjacency[0, 0])", "no self-loops", "2.0"]),
    ("no-pin", [[0, 1], [1, 0]], [0, 0],
     ["Assumption 4", "no directed path to follower(s) 1, 2", "spanning tree"]),
    ("isolated", [[0, 0, 0], [1, 0, 0], [0, 0, 0]], [1, 0, 0],
     ["Assumption 4", "follower(s) 3", "follower(s) 3 receive from nobody (isolated)"]),
    ("unreachable-cycle", [[0, 0, 0], [0, 0, 1], [0, 1, 0]], [1, 0, 0],
     ["Assumption 4", "no directed path to follower(s) 2, 3"]),
]


@pytest.mark.parametrize("adjacency, pinning, fragments", [c[1:] for c in TOPOLOGY_ERRORS],
                         ids=[c[0] for c in TOPOLOGY_ERRORS])
def test_topology_errors_name_the_offence(adjacency, pinning, fragments):
    with pytest.raises(GraphError) as ei:
        Topology(adjacency, pinning)
    msg = str(ei.value)
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_unreachable_but_not_isolated_is_not_called_isolated():
    # drones 2 and 3 receive from each other, so neither is isolated, but the leader reaches neither
    with pytest.raises(GraphError) as ei:
        Topology([[0, 0, 0], [0, 0, 1], [0, 1, 0]], [1, 0, 0])
    assert "isolated" not in str(ei.value)


def test_several_problems_reported_together():
    A = [[1.0, -1.0, 0.0], [np.nan, 0.0, 0.0], [0.0, 1.0, 0.0]]
    with pytest.raises(GraphError) as ei:
        Topology(A, [np.inf, -3.0, 0.0])
    msg = str(ei.value)
    assert "(5 problems)" in msg
    for frag in ["a_11 (adjacency[0, 0])", "a_12 (adjacency[0, 1])", "a_21 (adjacency[1, 0])",
                 "b_10 (pinning[0])", "b_20 (pinning[1])"]:
        assert frag in msg, frag
    assert len(re.findall(r"^  - ", msg, flags=re.M)) == 5


EDGE_ERRORS = [
    ("short-tuple", [(0, 1), (1,)], {}, ["edge 1:", "(source, target) or (source, target, weight)", "(1,)"]),
    ("long-tuple", [(0, 1), (1, 2, 1.0, 9)], {}, ["edge 1:", "(source, target, weight)", "(1, 2, 1.0, 9)"]),
    ("not-a-tuple", [(0, 1), 7], {}, ["edge 1:", "(source, target)", "7"]),
    ("negative-source", [(0, 1), (-1, 2)], {}, ["edge 1 source", "an integer >= 0", "-1"]),
    ("target-leader", [(0, 1), (1, 0)], {}, ["edge 1 target", "an integer >= 1", "received 0"]),
    ("float-drone", [(0, 1), (1.0, 2)], {}, ["edge 1 source", "an integer", "1.0"]),
    ("bool-drone", [(0, 1), (True, 2)], {}, ["edge 1 source", "an integer", "True"]),
    ("negative-weight", [(0, 1), (1, 2, -1.0)], {}, ["edge 1 weight", "a positive finite number", "-1.0"]),
    ("zero-weight", [(0, 1), (1, 2, 0.0)], {}, ["edge 1 weight", "a positive finite number", "0.0"]),
    ("nan-weight", [(0, 1), (1, 2, float("nan"))], {}, ["edge 1 weight", "a positive finite number", "nan"]),
    ("text-weight", [(0, 1), (1, 2, "heavy")], {}, ["edge 1 weight", "a positive finite number", "'heavy'"]),
    ("duplicate", [(0, 1), (1, 2), (1, 2, 3.0)], {}, ["edge 2:", "each edge once", "duplicate 1→2"]),
    ("duplicate-leader", [(0, 1), (0, 1)], {}, ["edge 1:", "each edge once", "duplicate leader→1"]),
    ("out-of-range", [(0, 1), (1, 5)], {"n": 3}, ["edge 1:", "between 1 and n = 3", "(1, 5)"]),
    ("source-out-of-range", [(0, 1), (4, 2)], {"n": 2}, ["edge 1:", "between 1 and n = 2", "(4, 2)"]),
    ("n-zero", [(0, 1)], {"n": 0}, ["at least one follower", "n = 0"]),
    ("no-edges", [], {}, ["at least one follower", "n = 0"]),
    ("self-loop", [(0, 1), (1, 1)], {}, ["a_11", "no self-loops"]),
]


@pytest.mark.parametrize("edges, kwargs, fragments", [c[1:] for c in EDGE_ERRORS], ids=[c[0] for c in EDGE_ERRORS])
def test_from_edges_errors_name_the_edge(edges, kwargs, fragments):
    with pytest.raises(GraphError) as ei:
        graph.from_edges(edges, **kwargs)
    msg = str(ei.value)
    for frag in fragments:
        assert frag in msg, (frag, msg)


def test_from_edges_gathers_every_bad_edge():
    with pytest.raises(GraphError) as ei:
        graph.from_edges([(0, 1), (1,), (-2, 1), (1, 2, -4.0)])
    msg = str(ei.value)
    assert "(3 problems)" in msg
    assert "edge 1:" in msg and "edge 2 source" in msg and "edge 3 weight" in msg


# ---------------------------------------------------------------------- property: Assumption 4
@st.composite
def random_graphs(draw):
    n = draw(st.integers(1, 6))
    weight = st.floats(0.5, 2.0, allow_nan=False, allow_infinity=False)
    A = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j and draw(st.booleans()):
                A[i, j] = draw(weight)
    b = np.array([draw(weight) if draw(st.integers(0, 3)) == 0 else 0.0 for _ in range(n)])
    return A, b


# Tolerance of "sigma_min > 0", relative to ||L + B||_2. With a follower unreachable, L + B
# has an exact zero singular value (the unreachable drones receive only from each other, so
# their rows of L + B sum to zero), which SVD returns as <= ~N eps ||L + B|| ~ 1e-15 ||L + B||.
# With every follower reachable, sigma_min / ||L + B|| can be small when strongly coupled
# groups hang on weak links, and shrinks geometrically with the nesting depth and the weight
# ratio: for N <= 6 and weights in [0.5, 2], a random search over 2e5 graphs with weights at
# the extremes {0.5, 2} found no ratio below 2.7e-6 (with weights in [0.1, 10] it reached
# 2e-12, too close to round-off to separate, hence the narrower range here). 1e-10 sits four
# to five orders of magnitude from both sides.
SINGULAR_RTOL = 1e-10


@settings(max_examples=300, deadline=None, derandomize=True)
@given(random_graphs())
def test_sigma_min_positive_iff_every_follower_reachable(g):
    A, b = g
    n = A.shape[0]
    reach = reachable_from_leader(A, b)
    C = np.diag(A.sum(axis=1))
    M = C - A + np.diag(b)
    scale = np.linalg.norm(M, 2) if np.any(M) else 1.0
    sigma = kron_sigma_min(M)
    assert (sigma > SINGULAR_RTOL * scale) == bool(reach.all())
    if reach.all():
        topo = Topology(A, b)
        assert math.isclose(topo.sigma_min, sigma, rel_tol=0, abs_tol=SVD_RTOL * scale)
    else:
        with pytest.raises(GraphError) as ei:
            Topology(A, b)
        unreachable = ", ".join(str(i + 1) for i in range(n) if not reach[i])
        assert f"no directed path to follower(s) {unreachable}," in str(ei.value)
