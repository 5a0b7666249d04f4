"""Property-based tests (hypothesis) of the invariants the toolkit relies on.

* graphs: a directed graph built around a spanning tree rooted at the leader always makes a
  valid :class:`~symform.graph.Topology` with ``sigma_min > 0``; a random graph does exactly
  when every follower is reachable from the leader (checked here by an independent
  fixed-point reachability), and invalid weights are each reported;
* the closed-loop identities that :mod:`symform.verify` proves hold at hypothesis-drawn gains
  inside the feasible set and random states, evaluated with CasADi;
* the applied torque ``u_sat`` of the formation's right-hand side is always within its
  bounds, for states up to 1e6, with ``u_cmd`` finite (so the saturation is not hiding a
  NaN); what NaN states do is documented by a test of its own;
* layouts round-trip (pack/get, labels/label_index, to_dict/from_dict) for random blocks.

Every test runs derandomized with a fixed number of examples (reproducible in CI) and no
deadline; the file runs in well under a minute.
"""
from __future__ import annotations

import functools
import json
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from symform import graph, scenario as scn, simulate as sim_mod, stability
from symform.closedloop import Formation
from symform.errors import GraphError, ParameterError
from symform.graph import Topology
from symform.law import PROTOCOLS
from symform.layout import AXES, Block, FormationLayout
from symform.model import PAPER_DRONE, DroneParams
from symform.verify.claims import HOLD_TOL, magnitudes
from symform.verify.paper import drone_claims
from symform.verify.setting import DroneSetting


def props(max_examples: int):
    """Reproducible settings: derandomized, no example database, no deadline."""
    return settings(max_examples=max_examples, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


WEIGHT = st.floats(0.5, 2.0, allow_nan=False, allow_infinity=False)

# "sigma_min > 0", relative to ||L + B||_2. With every follower reachable and weights in
# [0.5, 2], N <= 6, sigma_min / ||L + B|| stayed above 2.7e-6 in a search over 2e5 extreme
# graphs (tests/test_graph.py); with a follower unreachable L + B is exactly singular and SVD
# returns <= ~N eps ||L + B|| ~ 1e-15 ||L + B||. 1e-10 lies four decades from both.
SINGULAR_RTOL = 1e-10
# singular values of M and of kron(M, I_3) by two SVDs: backward stable, ~n eps ||M|| apart
SVD_RTOL = 1e-12


def reachable(A: np.ndarray, b: np.ndarray) -> list[bool]:
    """Followers the leader reaches, by relaxing 'i is reached if it hears the leader or a reached j'
    until nothing changes (pure Python, independent of symform.graph's breadth-first search)."""
    n = len(b)
    reached = [bool(b[i] > 0) for i in range(n)]
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if not reached[i] and any(A[i][j] > 0 and reached[j] for j in range(n)):
                reached[i] = changed = True
    return reached


# ====================================================================== graphs
@st.composite
def spanning_tree_graphs(draw):
    """A random directed graph that contains a spanning tree rooted at the leader, built
    constructively: followers join in a random order, each receiving from the leader or from a
    follower that joined before it; then random extra edges and pins are added."""
    n = draw(st.integers(1, 6))
    order = draw(st.permutations(range(n)))
    A = np.zeros((n, n))
    b = np.zeros(n)
    for k, i in enumerate(order):
        parent = draw(st.integers(-1, k - 1))            # -1: the leader
        if parent < 0:
            b[i] = draw(WEIGHT)
        else:
            A[i, order[parent]] = draw(WEIGHT)
    for i in range(n):
        for j in range(n):
            if i != j and A[i, j] == 0 and draw(st.integers(0, 3)) == 0:
                A[i, j] = draw(WEIGHT)
        if b[i] == 0 and draw(st.integers(0, 4)) == 0:
            b[i] = draw(WEIGHT)
    return A, b


@props(150)
@given(spanning_tree_graphs())
def test_spanning_tree_graphs_are_valid_with_positive_sigma_min(g):
    A, b = g
    topo = Topology(A, b)                                # must not raise
    M = np.diag(A.sum(axis=1)) - A + np.diag(b)
    scale = np.linalg.norm(M, 2)
    assert topo.sigma_min > SINGULAR_RTOL * scale
    # sigma_min((L + B) (x) I_3) = sigma_min(L + B), computed here on the 3N x 3N matrix
    kron = float(np.linalg.svd(np.kron(M, np.eye(3)), compute_uv=False).min())
    assert math.isclose(topo.sigma_min, kron, rel_tol=0, abs_tol=SVD_RTOL * scale)
    # L + B is then a nonsingular M-matrix: every eigenvalue has a positive real part (the
    # smallest is real and >= sigma_min > 2.7e-6 ||M||, far above eigenvalue round-off)
    assert np.min(np.linalg.eigvals(M).real) > SINGULAR_RTOL * scale
    assert all(reachable(A, b))
    assert graph.from_edges(topo.edges, topo.n) == topo  # the edge list round-trips


@st.composite
def random_graphs(draw):
    n = draw(st.integers(1, 6))
    A = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j and draw(st.booleans()):
                A[i, j] = draw(WEIGHT)
    b = np.array([draw(WEIGHT) if draw(st.integers(0, 3)) == 0 else 0.0 for _ in range(n)])
    return A, b


@props(200)
@given(random_graphs())
def test_topology_constructs_iff_every_follower_is_reachable(g):
    A, b = g
    reach = reachable(A, b)
    M = np.diag(A.sum(axis=1)) - A + np.diag(b)
    scale = np.linalg.norm(M, 2) if np.any(M) else 1.0
    sigma = float(np.linalg.svd(M, compute_uv=False).min())
    assert (sigma > SINGULAR_RTOL * scale) == all(reach)       # sigma_min > 0 iff Assumption 4
    if all(reach):
        assert math.isclose(Topology(A, b).sigma_min, sigma, rel_tol=0, abs_tol=SVD_RTOL * scale)
    else:
        with pytest.raises(GraphError) as ei:
            Topology(A, b)
        missing = ", ".join(str(i + 1) for i in range(len(b)) if not reach[i])
        assert f"no directed path to follower(s) {missing}," in str(ei.value)


BAD = st.sampled_from([-1.0, -1e-300, float("nan"), float("inf"), -float("inf")])


@props(150)
@given(st.integers(1, 5).flatmap(lambda n: st.tuples(
    st.lists(st.lists(st.one_of(st.just(0.0), WEIGHT, BAD), min_size=n, max_size=n), min_size=n, max_size=n),
    st.lists(st.one_of(st.just(0.0), WEIGHT, BAD), min_size=n, max_size=n))))
def test_every_invalid_weight_is_reported(g):
    A, b = np.array(g[0]), np.array(g[1])
    n = len(b)
    bad_a = [(i, j) for i in range(n) for j in range(n)
             if not (np.isfinite(A[i, j]) and A[i, j] >= 0) or (i == j and A[i, j] != 0)]
    bad_b = [i for i in range(n) if not (np.isfinite(b[i]) and b[i] >= 0)]
    assume(bad_a or bad_b)
    with pytest.raises(GraphError) as ei:
        Topology(A, b)
    msg = str(ei.value)
    for i, j in bad_a:
        assert f"a_{i + 1}{j + 1} (adjacency[{i}, {j}])" in msg
    for i in bad_b:
        assert f"b_{i + 1}0 (pinning[{i}])" in msg
    assert f"({len(bad_a) + len(bad_b)} problem" in msg            # all of them, in one error


# ====================================================================== closed-loop identities
@functools.lru_cache(maxsize=None)
def _claims():
    """SIDO (exact Omega_id' mode): the identities the verification proves, as CasADi functions."""
    cfg = PROTOCOLS["SIDO"]
    st_ = DroneSetting(cfg)
    out = {}
    for c in drone_claims(cfg):
        c = c.corrected if c.corrected is not None else c       # the corrected statements are the ones proved
        if c.kind == "identity":
            out[c.name] = c.function()
    ins = [sx for _, sx, _ in st_.space.inputs]
    mu1 = ca.Function("mu1", ins, [st_.present(st_.e["mu1"])])
    return st_, out, mu1


IDENTITIES = ("E_theta_derivative", "E_theta_closed_loop", "mu0_derivative", "E_omega_closed_loop_corrected",
              "Xi_perturbation_corrected")


def _logu(lo, hi):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


@st.composite
def feasible_points(draw):
    """Gains inside the feasible set of the Lyapunov conditions (lyapunov.conditions: per axis
    K_theta > 0, P_theta > 0, P_theta (K_omega - 1/2) > c^2, P_omega > 1/2), a graph weight sum
    c = deg + b > 0, and random states, neighbour sums, leader and disturbance values."""
    st_, _, _ = _claims()
    law = st_.law
    deg = draw(st.floats(0.0, 5.0))
    b = draw(st.floats(0.0, 3.0))
    assume(deg + b >= 0.05)
    c = deg + b
    p = {"deg": deg, "b": b}
    for ax in AXES:
        kt, pt = draw(_logu(0.1, 1000)), draw(_logu(0.1, 100))
        p[f"k_theta.{ax}"], p[f"p_theta.{ax}"] = kt, pt
        p[f"k_omega.{ax}"] = 0.5 + c * c / pt * (1 + draw(_logu(1e-3, 100)))
        p[f"p_omega.{ax}"] = 0.5 + draw(_logu(1e-3, 1000))
        p[f"inertia.{ax}"] = draw(_logu(1e-3, 0.1))
        lo = draw(st.floats(-10, 1))
        p[f"u_lower.{ax}"], p[f"u_upper.{ax}"] = lo, lo + draw(_logu(1e-3, 10))
        for name in ["h1", "h2"] + [f"rho{k}" for k in range(law.diff.order + 1)]:
            p[f"{name}.{ax}"] = draw(_logu(1e-3, 10))
    value = st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False)
    groups = []
    for name, sx, labels in st_.space.inputs:
        if name == "p":
            groups.append(np.array([p[lab] for lab in labels]))
        else:
            groups.append(np.array(draw(st.lists(value, min_size=sx.numel(), max_size=sx.numel()))))
    return p, groups


@pytest.mark.parametrize("name", IDENTITIES)
@props(60)
@given(point=feasible_points())
def test_closed_loop_identities_hold_at_feasible_gains(name, point):
    p, groups = point
    st_, funcs, mu1 = _claims()
    c = p["deg"] + p["b"]
    for ax in AXES:                                      # the point is feasible (the derived conditions)
        assert p[f"p_theta.{ax}"] * (p[f"k_omega.{ax}"] - 0.5) > c ** 2 and p[f"p_omega.{ax}"] > 0.5
        A = stability.error_matrix(p[f"k_theta.{ax}"], p[f"k_omega.{ax}"], p[f"p_theta.{ax}"], p[f"p_omega.{ax}"], c)
        assert np.max(np.linalg.eigvals(A).real) < 0     # and its linearised error dynamics are stable
    if name == "Xi_perturbation_corrected":
        # Xi differentiates D^' = -h1 |mu_1|^(1/2) sgn(mu_1) - ..., which is smooth only where mu_1 != 0
        m = np.abs(np.array(mu1(*groups)).ravel())
        assume(np.all(m > 1e-6))
    inputs = [g.reshape(-1, 1) for g in groups]
    (lhs, s_l), (rhs, s_r) = magnitudes(funcs[name], inputs)
    # the verification's own criterion: |lhs - rhs| <= HOLD_TOL = 1e-9 of the magnitude S of the
    # terms the evaluation combines (round-off is ~1e-13 S for the ~10^3 operations here)
    assert np.all(np.isfinite(lhs)) and np.all(np.isfinite(rhs))
    assert np.all(np.abs(lhs - rhs) <= HOLD_TOL * (s_l + s_r)), np.max(np.abs(lhs - rhs) / (s_l + s_r))


# ====================================================================== saturation
@functools.lru_cache(maxsize=None)
def _formation(bounds: tuple) -> Formation:
    sc = scn.paper()
    lo, hi = np.array(bounds[0]), np.array(bounds[1])
    drone = DroneParams(PAPER_DRONE.inertia, lo, hi)
    return sc.with_(drones=(drone,) * sc.n).formation("SIDO")


HUGE = st.one_of(st.floats(-1e6, 1e6, allow_nan=False, allow_subnormal=False), st.sampled_from([-1e6, 1e6, 0.0]))


@st.composite
def bounds(draw):
    lo = [draw(st.floats(-1.0, 0.5)) for _ in AXES]
    return tuple(lo), tuple(x + draw(_logu(1e-4, 2.0)) for x in lo)


@props(80)
@given(bounds(), st.data())
def test_applied_torque_is_always_within_bounds(bnd, data):
    f = _formation(bnd)
    x = np.array(data.draw(st.lists(HUGE, min_size=f.layout.size, max_size=f.layout.size)))
    t = data.draw(st.floats(0.0, 100.0))
    sig = np.array(f.rhs(x, t)[1]).ravel()
    u_cmd, u_sat = f.signal_layout.get(sig, "u_cmd"), f.signal_layout.get(sig, "u_sat")
    lo, hi = f.bounds()
    assert np.all(np.isfinite(u_cmd))                   # a finite state gives a finite command...
    assert np.all((lo <= u_sat) & (u_sat <= hi))        # ...and the applied torque is inside (exact: fmin/fmax)
    assert np.array_equal(u_sat, np.clip(u_cmd, lo, hi))


def test_what_a_nan_state_does_to_the_torque():
    """Documents the trap: fmin(fmax(NaN, lo), hi) is lo, not NaN.

    A NaN in drone 1's attitude makes its command NaN, yet its applied torque is the finite,
    full-scale lower bound on every axis; through the neighbour-acceleration loop the NaN
    also reaches a neighbour's command as a finite number. The right-hand side therefore
    cannot be trusted to flag NaN. The Python API never feeds it one: ``simulate()`` rejects
    a non-finite ``x0`` (naming the entry), and a state that turns non-finite during a run
    raises IntegrationError (simulate's own divergence check).
    """
    f = _formation(((-0.04, -0.04, -0.008), (0.04, 0.04, 0.008)))
    sc = scn.paper()
    x = f.initial_state(sc.theta0, sc.omega0)
    x[f.layout.slice(1, "theta")] = np.nan
    sig = np.array(f.rhs(x, 0.0)[1]).ravel()
    u_cmd, u_sat = f.signal_layout.get(sig, "u_cmd"), f.signal_layout.get(sig, "u_sat")
    lo, _ = f.bounds()
    assert np.all(np.isnan(u_cmd[0]))
    assert np.array_equal(u_sat[0], lo[0])               # NaN command -> full-scale lower torque
    assert np.all(np.isfinite(u_sat))
    with pytest.raises(ParameterError, match=r"x0: expected finite initial conditions, received theta\[1\]\.roll = nan"):
        sim_mod.simulate(f, x, dt=1e-3, horizon=0.01, backend="vm")


# ====================================================================== layouts
NAME = st.from_regex(r"[a-z][a-z0-9_]{0,6}", fullmatch=True)
COMPONENT = st.from_regex(r"[a-z0-9]{1,4}", fullmatch=True)


@st.composite
def blocks(draw, avoid=()):
    names = draw(st.lists(NAME.filter(lambda s: s not in avoid), min_size=0, max_size=5, unique=True))
    specs = []
    for name in names:
        size = draw(st.integers(1, 4))
        if draw(st.booleans()):
            comps = tuple(draw(st.lists(COMPONENT, min_size=size, max_size=size, unique=True)))
            specs.append((name, size, "doc", "unit", comps))
        else:
            specs.append((name, size))
    return Block(specs)


@st.composite
def layouts(draw):
    block = draw(blocks())
    shared = draw(blocks(avoid=block.names))
    return FormationLayout(block, draw(st.integers(1, 5)), shared)


@props(150)
@given(layouts(), st.data())
def test_layout_round_trips(lay, data):
    labels = lay.labels()
    assert len(labels) == lay.size == len(set(labels))              # one distinct label per entry
    assert [lay.label_index(lab) for lab in labels] == list(range(lay.size))
    # slices partition the flat vector
    covered = np.zeros(lay.size, dtype=int)
    for drone in range(1, lay.n + 1):
        for f in lay.block:
            covered[lay.slice(drone, f.name)] += 1
    for f in lay.shared:
        covered[lay.slice(None, f.name)] += 1
    assert np.all(covered == 1)
    # pack then get gives back every field exactly (the layout copies floats, never computes)
    value = st.floats(allow_nan=False, allow_subnormal=False)
    values = {}
    for f in lay.block:
        values[f.name] = np.array(data.draw(st.lists(value, min_size=lay.n * f.size, max_size=lay.n * f.size)))
        values[f.name] = values[f.name].reshape(lay.n, f.size)
    for f in lay.shared:
        values[f.name] = np.array(data.draw(st.lists(value, min_size=f.size, max_size=f.size)))
    flat = lay.pack(values)
    for name, v in values.items():
        np.testing.assert_array_equal(lay.get(flat, name), v)
        np.testing.assert_array_equal(lay.get(flat[None, None, :], name)[0, 0], v)   # leading axes kept
    for k, lab in enumerate(labels):
        assert flat[lay.label_index(lab)] == flat[k]
    # and the layout itself survives JSON
    back = FormationLayout.from_dict(json.loads(json.dumps(lay.to_dict())))
    assert back == lay and back.labels() == labels
