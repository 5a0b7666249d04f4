"""Software-in-the-loop: the paper formation with every torque from the sampled controller.

Compared (stated tolerances, each with its reason):

* compiled C (double) against the Python/CasADi controller: the same trajectory. The step
  is bit-identical on x86-64 (tests/test_codegen.py), so the runs agree to round-off; we
  allow 1e-12 relative in case a platform contracts a*b+c.
* compiled C (float) against the Python controller: the same metrics within TOL_FLOAT. The
  float state carries a relative rounding of 6e-8 per operation on attitudes of ~0.2 rad,
  i.e. ~1e-8 rad against errors of ~1e-5 rad (1e-3 relative per rounding, accumulated by the
  observer's integrators): measured at most 0.3 % (tracking) and 3.8 % (consistency) over
  the paper's 20 s.
* the sampled loop against the continuous-time simulation (``estimated`` Omega_dot, RK4
  1e-4 s): the differences are the sampling's -- a zero-order hold at 1 kHz on loops with
  K = 500 1/s (K T = 0.5), and neighbour data one period old. Over [1, 2] s the tracking
  error is the auxiliary system's slow (P = 3, 1 1/s) release of what the first
  milliseconds of saturation charged, resolved by two samples instead of 29 RK4 steps: ~20 %
  apart at 1 kHz, shrinking with the period (first order). Over the paper's 20 s window the
  steady-state errors agree to TOL_CONT (slow test).
"""
from __future__ import annotations

import numpy as np
import pytest

from codegen_support import needs_cc
from symform import metrics, scenario, simulate
from symform.codegen import sil
from symform.errors import ParameterError

#: float C against the Python controller (see module docstring); relative, per drone and metric
TOL_FLOAT = {"tracking_error_max": 0.01, "tracking_error_rms": 0.01, "consistency_error_max": 0.1,
             "consistency_error_rms": 0.1}
#: sampled (1 kHz) against continuous, over [1, 2] s: 25 % (measured 19-22 %)
TOL_CONT_SHORT = 0.25
#: sampled (1 kHz) against continuous over [10, 20] s (slow test), relative, per axis: the
#: tracking errors (measured max -24 %..+15 %, RMS -21 %..+3 % over SIDO, IDO, COM),
#: consistency (-35 %..+120 %: each follower tracks neighbour data one period old, while the
#: continuous followers replicate drone 1 almost exactly)
TOL_CONT = {"tracking_error_max": 0.3, "tracking_error_rms": 0.3, "consistency_error_max": 1.5}


@pytest.fixture(scope="module")
def paper():
    return scenario.paper()


def _continuous(sc, protocol, horizon):
    F = sc.formation(protocol, omega_dot="estimated")
    res = simulate.simulate(F, F.initial_state(sc.theta0, sc.omega0), dt=1e-4, horizon=horizon, sample_every=10)
    return metrics.compute(res, sc.sim.window_start, sc.sim.dtilde_threshold)


def _rel(a, b):
    a, b = np.atleast_1d(a).astype(float), np.atleast_1d(b).astype(float)
    return np.max(np.where((a == 0) & (b == 0), 0.0, np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def _same_metrics(a, b, rel=1e-9) -> bool:
    """Every metric of two DroneMetrics equal to ``rel`` (None only with None)."""
    da, db = a.to_dict(), b.to_dict()
    for k in da:
        x, y = da[k], db[k]
        if x is None or y is None:
            if x is not y:
                return False
        elif not np.allclose(x, y, rtol=rel, atol=1e-15):
            return False
    return True


def _period_share(run) -> float:
    """One controller period as a share (pp) of the run's plant steps."""
    return 100.0 * run.result.meta["substeps"] / run.result.meta["steps"]


@needs_cc
def test_compiled_loop_equals_python_loop(paper, tmp_path):
    """1 s of the SIDO formation, 1000 periods x 4 drones: C double and Python, same trajectory."""
    py = sil.run(paper, "SIDO", horizon=1.0, backend="python", sample_every=5)
    c = sil.run(paper, "SIDO", horizon=1.0, backend="c", sample_every=5, build_dir=tmp_path)
    assert py.faults.max() == c.faults.max() == 0
    assert py.torque.shape == c.torque.shape == (1000, 4, 3)
    assert np.all(np.abs(c.torque - py.torque) <= 1e-12 * np.max(np.abs(py.torque)))
    assert np.all(np.abs(c.result.x - py.result.x) <= 1e-12 * np.maximum(np.abs(py.result.x), 1e-12))
    assert all(_same_metrics(a, b) for a, b in zip(c.metrics.drones, py.metrics.drones))


@needs_cc
def test_float_loop_has_the_metrics_of_the_double_loop(paper, tmp_path):
    py = sil.run(paper, "SIDO", horizon=1.0, backend="python")
    c = sil.run(paper, "SIDO", horizon=1.0, backend="c", build_dir=tmp_path, spec_changes={"precision": "float"})
    assert c.specs[0].precision == "float" and c.faults.max() == 0
    lo, hi = paper.drones[0].u_lower, paper.drones[0].u_upper
    assert np.all(c.torque >= lo.astype(np.float32)) and np.all(c.torque <= hi.astype(np.float32))
    for a, b in zip(c.metrics.drones, py.metrics.drones):
        for name, tol in TOL_FLOAT.items():
            assert _rel(getattr(a, name), getattr(b, name)) <= tol, (a.drone, name)
        assert abs(a.saturation_violation_pct - b.saturation_violation_pct) <= _period_share(c) + 1e-12


def test_sampled_loop_against_continuous_short(paper):
    """[1, 2] s: tracking errors within 25 %, saturation within 2 periods, D~ within 3 %."""
    run = sil.run(paper, "SIDO", horizon=2.0, backend="python")
    cont = _continuous(paper, "SIDO", 2.0)
    assert run.faults.max() == 0
    for a, b in zip(run.metrics.drones, cont.drones):
        assert _rel(a.tracking_error_max, b.tracking_error_max) <= TOL_CONT_SHORT, a.drone
        assert _rel(a.tracking_error_rms, b.tracking_error_rms) <= TOL_CONT_SHORT, a.drone
        assert abs(a.saturation_violation_pct - b.saturation_violation_pct) <= 2 * _period_share(run) + 1e-12
        assert _rel(a.dtilde_max_window, b.dtilde_max_window) <= 0.03
    # the result is a SimulationResult in the continuous layouts: signals by label work
    assert run.result.x.shape[1] == paper.formation("SIDO").layout.size
    assert np.isfinite(run.result["d_hat[2].roll"]).all() and run.result.meta["method"] == "sil-python"


def test_sampled_loop_converges_to_continuous_with_the_period(paper):
    """0.2 s: the tracking-error difference to the continuous run falls as T halves
    (1 ms -> 0.5 ms -> 0.25 ms; measured 21 %, 10 %, 5 %) -- the gap is the sampling's."""
    cont = _continuous(paper, "SIDO", 0.2)
    gaps = []
    for T, sub in ((1e-3, 10), (5e-4, 5), (2.5e-4, 5)):
        run = sil.run(paper, "SIDO", horizon=0.2, backend="python", substeps=sub, spec_changes={"period": T})
        gaps.append(max(_rel(a.tracking_error_max, b.tracking_error_max) for a, b in zip(run.metrics.drones,
                                                                                       cont.drones)))
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 0.06 and gaps[0] / gaps[2] > 3


def test_recording_and_bad_arguments(paper):
    run = sil.run(paper, "IDO", horizon=0.01, backend="python", record=3, sample_every=1)
    assert len(run.recording) == 10 and len(run.recording[0].slots) == 2
    assert run.recording[0].leader_weight == 0.0 and run.recording[0].slots[0].weight == 1.0
    with pytest.raises(ParameterError, match="backend"):
        sil.run(paper, backend="fortran")
    with pytest.raises(ParameterError, match="whole number of periods"):
        sil.run(paper, horizon=0.0105)
    with pytest.raises(ParameterError, match="record"):
        sil.run(paper, horizon=0.01, record=9)
    with pytest.raises(ParameterError, match="slots"):
        sil.run(paper, horizon=0.01, spec_changes={"max_in_degree": 1})


@pytest.mark.slow
@needs_cc
@pytest.mark.parametrize("protocol", ["SIDO", "IDO", "COM"])
def test_paper_run_20s(paper, tmp_path, protocol):
    """The paper's 20 s: C double = Python; float within TOL_FLOAT; sampled against continuous
    within TOL_CONT (tracking, consistency) for every protocol, and SIDO's saturation share
    within one period. IDO/COM followers violate longer than in the continuous run, whose
    followers command exactly their predecessor's saturated torque (on the bound, where the
    strict count is discontinuous); sampled, each sees that torque a period late."""
    py = sil.run(paper, protocol, backend="python")
    c = sil.run(paper, protocol, backend="c", build_dir=tmp_path / "d")
    f = sil.run(paper, protocol, backend="c", build_dir=tmp_path / "f", spec_changes={"precision": "float"})
    cont = _continuous(paper, protocol, paper.sim.horizon)
    assert np.all(np.abs(c.torque - py.torque) <= 1e-12 * np.max(np.abs(py.torque)))
    for a, b, g, k in zip(py.metrics.drones, cont.drones, f.metrics.drones, c.metrics.drones):
        assert _same_metrics(k, a)
        for name, tol in TOL_FLOAT.items():
            assert _rel(getattr(g, name), getattr(a, name)) <= tol, (protocol, a.drone, name)
        for name, tol in TOL_CONT.items():
            if name.startswith("consistency") and getattr(b, name) < 1e-9:
                # continuous followers replicate drone 1 to round-off (COM): only the size matters
                assert getattr(a, name) < 1e-6
                continue
            assert _rel(getattr(a, name), getattr(b, name)) <= tol, (protocol, a.drone, name)
        if protocol == "SIDO":
            assert abs(a.saturation_violation_pct - b.saturation_violation_pct) <= _period_share(py) + 1e-12


# ---------------------------------------------------------------------- faults in flight
def test_lost_link_is_an_invalid_slot_and_an_isolated_drone_holds_or_faults(paper):
    """Link 1 -> 2 lost on [0.2, 0.4) s: drone 2's only slot is invalid on exactly those 200
    samples. With ``isolated="hold"`` (default) it is pinned to the attitude it measured at
    0.2 s, as the continuous model does, and never faults; with ``"fault"`` it faults with
    FAULT_NO_REFERENCE on exactly those samples (safe torque). Drone 1, upstream of the link,
    flies bit for bit as without the fault either way."""
    from symform.codegen.discrete import FAULT_NO_REFERENCE
    from symform.faults import LinkLoss, UnreachableWarning

    sc = paper.with_(faults=(LinkLoss(edge=(1, 2), start=0.2, end=0.4),))
    with pytest.warns(UnreachableWarning, match=r"follower\(s\) 2 unreachable from the leader from 0.2 s to 0.4 s "
                                                r"\(2 receiving from nobody: attitude hold\)"):
        held = sil.run(sc, "SIDO", horizon=0.6, backend="python", record=2, sample_every=1)
    with pytest.warns(UnreachableWarning, match=r"\(2 receiving from nobody: FAULT_NO_REFERENCE, safe torque\)"):
        faulted = sil.run(sc, "SIDO", horizon=0.6, backend="python", record=2, sample_every=1, isolated="fault")
    plain = sil.run(paper, "SIDO", horizon=0.6, backend="python", sample_every=1)
    lost = np.zeros(600, bool)
    lost[200:400] = True
    for run in (held, faulted):
        assert np.array_equal([not inp.slots[0].valid for inp in run.recording], lost)
        assert all(inp.slots[0].weight == (0.0 if lost[k] else 1.0) for k, inp in enumerate(run.recording))
        assert not run.faults[:, [0, 2, 3]].any()
        assert np.array_equal(run.result["theta[1].roll"], plain.result["theta[1].roll"])
        assert not np.array_equal(run.result["theta[2].roll"], plain.result["theta[2].roll"])
        assert run.result.meta["faults"]["unreachable"][0]["drones"] == [2]
    # hold: pinned (weight 1) to the attitude measured at sample 200, zero derivatives; no fault
    assert not held.faults.any() and np.array_equal(held.holding[:, 1], lost) and not held.holding[:, [0, 2, 3]].any()
    at_loss = held.recording[200].theta
    for k in range(600):
        inp = held.recording[k]
        if lost[k]:
            assert inp.leader_weight == 1.0 and np.array_equal(inp.theta0, at_loss)
            assert not inp.dtheta0.any() and not inp.ddtheta0.any()
        else:
            assert inp.leader_weight == 0.0
    # fault: the safe torque on exactly the lost samples
    assert np.array_equal(faulted.faults[:, 1], np.where(lost, FAULT_NO_REFERENCE, 0)) and not faulted.holding.any()
    assert np.all(faulted.torque[lost, 1] == faulted.specs[1].safe_torque)
    with pytest.raises(ParameterError, match="isolated: expected one of 'hold', 'fault', received 'drift'"):
        sil.run(sc, horizon=0.01, isolated="drift")


def test_attitude_hold_is_the_continuous_models(paper):
    """The same link loss, window [0.2, 0.6] s: drone 2's tracking error, held sampled and
    held continuous (``estimated`` mode), within TOL_CONT_SHORT (the sampling's gap, as
    without faults; measured 15 %)."""
    from symform.faults import LinkLoss

    sc = paper.with_(faults=(LinkLoss(edge=(1, 2), start=0.2, end=0.4),))
    with pytest.warns(UserWarning):
        run = sil.run(sc, "SIDO", horizon=0.6, backend="python", window_start=0.2)
        F = sc.formation("SIDO", omega_dot="estimated")
    res = simulate.simulate(F, F.initial_state(sc.theta0, sc.omega0), dt=1e-4, horizon=0.6, sample_every=10)
    cont = metrics.compute(res, 0.2, sc.sim.dtilde_threshold)
    for a, b in zip(run.metrics.drones, cont.drones):
        assert _rel(a.tracking_error_max, b.tracking_error_max) <= TOL_CONT_SHORT, a.drone


def test_switch_and_delay_reach_the_slots(paper):
    """A switch at 0.1 s re-weights the slots and the pinning; a 3 ms delay makes every
    received message 1 + 3 periods old (its tick, the producer's sample count, says so)."""
    from symform.faults import Delay, Switch

    edges = ((0, 1), (1, 2), (0, 3, 2.0), (2, 4), (3, 4, 0.5))        # drone 3 pinned, 1 -> 3 and 2 -> 3 dropped
    sc = paper.with_(faults=(Switch(at=0.1, edges=edges), Delay(seconds=0.003)))
    run = sil.run(sc, "SIDO", horizon=0.2, backend="python", record=3, sample_every=1)
    for k, inp in enumerate(run.recording):
        before = k < 100
        assert inp.leader_weight == (0.0 if before else 2.0)
        assert [(s.weight, s.valid) for s in inp.slots] == ([(1.0, True)] * 2 if before else [(0.0, False)] * 2)
        if k >= 5:
            assert [s.message.tick for s in inp.slots] == [k - 4] * 2, k
    with pytest.raises(ParameterError, match=r"delay: expected a whole number of controller periods \(0.001 s\), "
                                             r"received 0.0025 s"):
        sil.run(paper.with_(faults=(Delay(seconds=0.0025),)), horizon=0.01)
    with pytest.raises(ParameterError, match=r"fault time: expected a whole number of controller periods"):
        sil.run(paper.with_(faults=(Switch(at=0.0105, edges=edges),)), horizon=0.02)


def test_noise_is_the_continuous_runs_noise_at_the_same_plant_step(paper):
    """The controller reads Theta + n_theta(k * substeps): the counter-based noise of the
    continuous run, so both see the same draws. theta + n - theta recovers n to one ulp of
    theta (|theta| < 1 rad: 2.2e-16)."""
    from symform.faults import Noise, noise_samples

    noise = Noise(attitude_std=1e-4, rate_std=1e-3, seed=11)
    run = sil.run(paper.with_(faults=(noise,)), "SIDO", horizon=0.02, backend="python", record=4, sample_every=1)
    n_th, n_om = noise_samples(noise, np.arange(21) * 10, 4)
    theta = run.result.state("theta")[:, 3]                             # drone 4, every sample
    omega = run.result.state("omega")[:, 3]
    got_th = np.array([inp.theta for inp in run.recording]) - theta[:20]
    got_om = np.array([inp.omega for inp in run.recording]) - omega[:20]
    np.testing.assert_allclose(got_th, n_th[:20, 3], rtol=0, atol=2.3e-16)
    np.testing.assert_allclose(got_om, n_om[:20, 3], rtol=0, atol=2.3e-16 * max(1.0, np.abs(omega).max()))
    assert np.abs(n_th).max() > 1e-5                                    # the noise is there to be seen


def test_dead_actuator_reaches_the_plant_like_the_continuous_run(paper):
    """Drone 1's roll actuator dead from 0.5 s: over [0.5, 1] s its roll error more than
    doubles, sampled and continuous alike, and they agree within TOL_CONT_SHORT (the
    sampling's gap, as without the fault; measured 7 %)."""
    from symform.faults import ActuatorFault

    sc = paper.with_(faults=(ActuatorFault(drone=1, axis="roll", effectiveness=0.0, start=0.5),))
    run = sil.run(sc, "SIDO", horizon=1.0, backend="python", window_start=0.5)
    plain = sil.run(paper, "SIDO", horizon=1.0, backend="python", window_start=0.5)
    F = sc.formation("SIDO", omega_dot="estimated")
    res = simulate.simulate(F, F.initial_state(sc.theta0, sc.omega0), dt=1e-4, horizon=1.0, sample_every=10)
    cont = metrics.compute(res, 0.5, sc.sim.dtilde_threshold)
    a, b, c = (m.drones[0].tracking_error_max[0] for m in (run.metrics, cont, plain.metrics))
    assert a > 2 * c and b > 2 * c
    assert _rel(a, b) <= TOL_CONT_SHORT
    assert np.all(run.torque[500:, 0, 0] != 0)                          # the controller still commands roll


@needs_cc
def test_compiled_loop_equals_python_loop_under_faults(paper, tmp_path):
    """Link loss, switch, delay and noise together: C double and Python, same torques."""
    from symform.faults import Delay, LinkLoss, Noise, Switch

    sc = paper.with_(faults=(LinkLoss(edge=(2, 4), start=0.05, end=0.1), Delay(seconds=0.002),
                             Switch(at=0.15, edges=((0, 1), (1, 2), (1, 3), (2, 4), (3, 4))),
                             Noise(attitude_std=1e-5, seed=2)))
    py = sil.run(sc, "SIDO", horizon=0.2, backend="python")
    c = sil.run(sc, "SIDO", horizon=0.2, backend="c", build_dir=tmp_path)
    assert np.all(np.abs(c.torque - py.torque) <= 1e-12 * np.max(np.abs(py.torque)))
    assert np.array_equal(c.faults, py.faults)
    assert all(_same_metrics(a, b) for a, b in zip(c.metrics.drones, py.metrics.drones))
