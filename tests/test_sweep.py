"""Monte Carlo and batches: every executor, and the one-call CasADi thread map, agree."""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

from symform import native, scenario, sweep
from symform.errors import ParameterError
from symform.study import run_protocols

SC = scenario.paper().with_sim(horizon=0.05)


def test_initial_states_are_drawn_reproducibly_around_the_scenarios():
    a = sweep.draw_initial_states(SC, 5, seed=7, theta_spread=0.1, omega_spread=0.2)
    b = sweep.draw_initial_states(SC, 5, seed=7, theta_spread=0.1, omega_spread=0.2)
    assert a[0].shape == (5, 4, 3) and np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert np.all(np.abs(a[0]) <= 0.1) and np.all(np.abs(a[1]) <= 0.2)
    with pytest.raises(ParameterError) as e:
        sweep.draw_initial_states(SC, 0, theta_spread=-1)
    assert "runs" in str(e.value) and "theta_spread" in str(e.value)   # both problems, together


@pytest.mark.skipif(not native.available(), reason="threads only share the cores on the compiled path")
def test_every_executor_gives_the_same_metrics():
    """Same compiled code, same inputs: identical doubles whatever runs them."""
    serial = sweep.monte_carlo(SC, "SIDO", runs=4, seed=3)
    with ThreadPoolExecutor(2) as ex:
        threads = sweep.monte_carlo(SC, "SIDO", runs=4, seed=3, executor=ex)
    with ProcessPoolExecutor(2) as ex:
        procs = sweep.monte_carlo(SC, "SIDO", runs=4, seed=3, executor=ex)
    assert serial.runs == 4
    for other in (threads, procs):
        for name in ("tracking_error_max", "consistency_error_rms", "saturation_violation_pct"):
            assert np.array_equal(serial.values(name), other.values(name)), name
    # different initial states give different runs (the study is not degenerate)
    tm = serial.values("tracking_error_max", 2)
    assert not np.allclose(tm[0], tm[1])


@pytest.mark.skipif(not native.available(), reason="batch_map runs the compiled function")
def test_the_casadi_thread_map_equals_one_run_at_a_time():
    F = SC.formation("IDO")
    th, om = sweep.draw_initial_states(SC, 3, seed=5)
    x0s = np.array([F.initial_state(th[r], om[r]) for r in range(3)])
    mapped = sweep.batch_map(F, x0s, dt=SC.sim.dt, horizon=SC.sim.horizon, sample_every=SC.sim.sample_every,
                             workers=2)
    one = sweep.monte_carlo(SC, "IDO", runs=3, seed=5)
    for a, b in zip(mapped, one.metrics):
        for da, db in zip(a.drones, b.drones):
            # the same compiled chunk, called through CasADi's map instead of symform's C loop
            assert np.allclose(da.tracking_error_rms, db.tracking_error_rms, rtol=1e-12, atol=0)
            assert da.saturation_violation_pct == db.saturation_violation_pct
    with pytest.raises(ParameterError, match="workers"):
        sweep.batch_map(F, x0s, dt=SC.sim.dt, horizon=SC.sim.horizon, workers=0)


def test_protocols_in_parallel_equal_protocols_in_turn():
    a = run_protocols(SC, workers=1)
    b = run_protocols(SC, workers=2)
    assert list(a) == list(b) == ["SIDO", "IDO", "COM"]
    for name in a:
        assert np.array_equal(a[name].result.x, b[name].result.x)
        assert np.array_equal(a[name].result.aggregates, b[name].result.aggregates)


def test_unknown_protocol_is_refused_before_anything_runs():
    from symform.errors import ScenarioError

    with pytest.raises(ScenarioError, match="unknown protocol"):
        sweep.monte_carlo(SC, "NOPE", runs=2)


def test_monte_carlo_runs_faults_and_batch_map_refuses_them():
    """The Executor path carries a scenario's faults; batch_map, which cannot, says so."""
    from symform.faults import LinkLoss

    from symform.faults import UnreachableWarning

    faulty = SC.with_(faults=(LinkLoss(edge=(1, 2), start=0.01),))      # drone 2 loses drone 1 at 10 ms
    with ThreadPoolExecutor(2) as ex, pytest.warns(UnreachableWarning,
                                                   match=r"follower\(s\) 2 unreachable from the leader from 0.01 s"):
        mc = sweep.monte_carlo(faulty, "SIDO", runs=2, seed=3, executor=ex)
    plain = sweep.monte_carlo(SC, "SIDO", runs=2, seed=3)
    # drone 2 receives from drone 1 alone, so it then receives from nobody (and holds its attitude):
    # its error differs from the fault-free run's; drone 1's (upstream) is the same bit for bit
    assert not np.array_equal(mc.values("tracking_error_max", 2), plain.values("tracking_error_max", 2))
    assert np.array_equal(mc.values("tracking_error_max", 1), plain.values("tracking_error_max", 1))
    with pytest.warns(UnreachableWarning):
        F = faulty.formation("SIDO")
    with pytest.raises(ParameterError, match="without faults for batch_map.*received one with 1 fault"):
        sweep.batch_map(F, F.initial_state(faulty.theta0, faulty.omega0)[None], dt=SC.sim.dt,
                        horizon=SC.sim.horizon)
