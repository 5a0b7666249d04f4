"""symform.native_step: the stored interval coupled in C, against CasADi's own chunk.

The C of native_step only couples CasADi-generated per-drone functions (neighbour sums, level
order, buffers); the arithmetic is CasADi's. Its sums add the same doubles in the same order as
CasADi's dense-times-sparse products, from 0.0, so the claim is **bit identity** with the mapped
(not expanded) CasADi chunk compiled with the same flags: every comparison below has tolerance 0.
Against the virtual machine (another evaluator of the same functions) the tolerance is
``test_native``'s round-off one.
"""
from __future__ import annotations

import ctypes

import numpy as np
import pytest

from symform import graph, law, model, native, native_step, observer, simulate as sim_mod, stepping
from symform.closedloop import Formation
from symform.faults import ActuatorFault
from symform.simulate import Envelope, simulate

pytestmark = pytest.mark.skipif(not native.available(), reason="no C compiler: the compiled path cannot be tested")

DT = 1e-4


def weighted_dag(n, seed=5):
    """Acyclic with weights != 1, leader pinned to 2 drones; level order differs from drone order."""
    rng = np.random.default_rng(seed)
    edges = [(0, 1, 1.0), (0, 3, 0.5)]
    for i in range(2, n + 1):
        if i == 3:
            continue
        for j in sorted(set(rng.integers(1, i, size=rng.integers(1, 4)).tolist())):
            edges.append((j, i, float(rng.uniform(0.3, 2.0))))
    return graph.from_edges(edges, n)


def formation(protocol="SIDO", topo=None, n=None, hetero=False, **changes):
    topo = topo or weighted_dag(n)
    cfg = law.PROTOCOLS[protocol].with_(**changes)
    drones = model.PAPER_DRONE
    if hetero:                                   # per-drone parameters: the kernel's p input is not empty
        drones = [model.DroneParams(inertia=model.PAPER_DRONE.inertia * (1 + 0.05 * i),
                                    u_lower=model.PAPER_DRONE.u_lower, u_upper=model.PAPER_DRONE.u_upper)
                  for i in range(topo.n)]
    return Formation(topo, drones, law.PAPER_GAINS, model.PAPER_LEADER, model.PAPER_DISTURBANCE, cfg,
                     observer.PAPER_DIFFERENTIATOR)


def start(F, seed=0):
    rng = np.random.default_rng(seed)
    x0 = F.initial_state(rng.uniform(-0.3, 0.3, (F.n, 3)), rng.uniform(-0.2, 0.2, (F.n, 3)))
    return x0


def both(F, every, method="rk4", envelope=None):
    """(native_step's loop, the mapped CasADi chunk's loop), compiled with the same flags."""
    mem = stepping.Memory(F, DT, envelope)
    stop = -1 if mem.flag is None else mem.flag
    src, sizes = native_step.chunk_source(F, DT, every, method, envelope)
    ours = native.compile_loop_source(native_step.NAME, src, sizes, stop=stop)
    ref = native.compile_loop(sim_mod._chunk_function(F, DT, every, method, False, envelope), stop=stop)
    return ours, ref, mem


CASES = {
    "SIDO-levels": dict(protocol="SIDO", n=12),
    "IDO": dict(protocol="IDO", n=9),
    "COM": dict(protocol="COM", n=9),
    "SIDO-heterogeneous": dict(protocol="SIDO", n=10, hetero=True),
    "SIDO-no-loop": dict(protocol="SIDO", n=10, omega_dot="none"),
    "SIDO-estimated": dict(protocol="SIDO", n=10, omega_dot="estimated"),
    "paper-graph": dict(protocol="SIDO", topo=graph.paper_default()),
}


def _grid():
    """Every case at the default interval; the other intervals and methods on one case by default
    (each case compiles two libraries, ~5 s), on every case in the slow run."""
    out = []
    for every, method in [(10, "rk4"), (1, "rk4"), (7, "euler")]:
        for case in CASES:
            slow = (every, method) != (10, "rk4") and case != "SIDO-levels"
            out.append(pytest.param(case, every, method, id=f"{case}-{every}-{method}",
                                    marks=[pytest.mark.slow] if slow else []))
    return out


@pytest.mark.parametrize("case, every, method", _grid())
def test_interval_is_bit_identical_to_casadis_chunk(case, every, method):
    F = formation(**CASES[case])
    assert native_step.unsupported(F, method) is None
    ours, ref, mem = both(F, every, method)
    y0 = mem.initial(F, start(F))
    m = 12
    done_a, a = ours.run(y0, m)
    done_b, b = ref.run(y0, m)
    assert done_a == done_b == m
    for name, u, v in zip(native_step.OUTPUTS, a, b):
        assert np.isfinite(u).all(), name
        assert np.array_equal(u, v), f"{name}: {np.count_nonzero(u != v)} entries differ, max {np.abs(u - v).max():.3g}"


def test_the_level_order_is_not_the_drone_order_here():
    """The cases above exercise the level-order sums (else a drone-order bug could pass)."""
    F = formation(n=12)
    assert F.loop_method == "levels"
    assert not np.array_equal(F.level_order, np.arange(F.n))
    assert np.any((F.topology.adjacency != 0) & (F.topology.adjacency != 1))     # weights != 1 are summed


def test_envelope_stops_at_the_same_interval_with_the_same_record():
    F = formation(n=10)
    env = Envelope(omega=0.25)                  # the start has |Omega| up to 0.2 rad/s
    ours, ref, mem = both(F, 10, "rk4", env)
    y0 = mem.initial(F, start(F))
    done_a, a = ours.run(y0, 300)
    done_b, b = ref.run(y0, 300)
    assert done_a == done_b
    assert done_a < 300 and a[0][done_a - 1, mem.flag] == 1.0, "expected the run to leave the envelope"
    for u, v in zip(a, b):
        assert np.array_equal(u, v)


def test_loop_function_is_a_casadi_external_with_the_chunks_interface():
    """``loop.function`` (used in CasADi graphs, e.g. sweep.batch_map's thread map) is the same function."""
    F = formation(n=10)
    ours, ref, mem = both(F, 10)
    y0 = mem.initial(F, start(F))
    f, g = ours.function, ref.function
    assert [f.name_out(k) for k in range(f.n_out())] == list(native_step.OUTPUTS)
    assert [f.nnz_out(k) for k in range(3)] == [g.nnz_out(k) for k in range(3)]
    for u, v in zip(f(y0), ours.run(y0, 1)[1]):
        assert np.array_equal(np.array(u).ravel(), v[0])
    mapped = f.map(3, "thread", 2)              # each thread its own work arrays: reentrant
    out = np.array(mapped(np.column_stack([y0, y0 * 0.5, y0 * 0.25]))[0])
    assert np.array_equal(out[:, 1], np.array(f(y0 * 0.5)[0]).ravel())


def test_native_loop_uses_it_where_supported_and_falls_back_elsewhere():
    for F in (formation(n=sim_mod.NATIVE_EXPAND_UP_TO + 2), formation(topo=graph.paper_default())):
        loop = sim_mod.native_loop(F, DT, 10, "rk4", required=True)
        assert hasattr(ctypes.CDLL(str(loop.info.library)), "sf_stage0"), F.n     # native_step's library
    ring = formation(topo=graph.ring(4))
    assert "jacobi" in native_step.unsupported(ring, "rk4")
    loop = sim_mod.native_loop(ring, DT, 10, "rk4", required=True)
    assert not hasattr(ctypes.CDLL(str(loop.info.library)), "sf_stage0")          # CasADi's (flat) chunk


def test_unsupported_names_the_reason():
    F = formation(n=10)
    assert "explicit" in native_step.unsupported(F, "cvodes")
    faulty = Formation(F.topology, model.PAPER_DRONE, law.PAPER_GAINS, model.PAPER_LEADER, model.PAPER_DISTURBANCE,
                       law.PROTOCOLS["SIDO"], observer.PAPER_DIFFERENTIATOR,
                       faults=(ActuatorFault(drone=2, axis="yaw", effectiveness=0.5, start=0.0),))
    assert "faults" in native_step.unsupported(faulty, "rk4")
    with pytest.raises(ValueError, match="faults"):
        native_step.chunk_source(faulty, DT, 10, "rk4")


def test_simulate_above_the_flat_size_equals_the_virtual_machine():
    F = formation(n=12)
    x0 = start(F)
    a = simulate(F, x0, dt=DT, horizon=0.02, sample_every=10, backend="native")
    b = simulate(F, x0, dt=DT, horizon=0.02, sample_every=10, backend="vm")
    # 200 steps; the VM evaluates the same functions (test_native's round-off tolerance)
    for name in ("x", "signals", "aggregates"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-15), name
