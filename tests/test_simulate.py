"""Simulation: the one-call fixed-step path against independent integrators and itself."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from conftest import hand_rk4
from scipy.integrate import solve_ivp

from symform import graph, law, metrics, model, observer, scenario, simulate as sim_mod
from symform.closedloop import Formation
from symform.errors import IntegrationError, ParameterError, ResultFileError, StabilityWarning
from symform.simulate import SimulationResult, simulate

WIDE = model.DroneParams(inertia=[6.23e-3, 6.23e-3, 1.12e-3], u_lower=[-1e6] * 3, u_upper=[1e6] * 3)


def formation(protocol="SIDO", drone=model.PAPER_DRONE, topo=None, gains=law.PAPER_GAINS, **changes):
    cfg = law.PROTOCOLS.get(protocol, law.LawConfig(protocol)).with_(**changes)
    return Formation(topo or graph.paper_default(), drone, gains, model.PAPER_LEADER, model.PAPER_DISTURBANCE,
                     cfg, observer.PAPER_DIFFERENTIATOR)


@pytest.mark.parametrize("protocol", ["SIDO", "COM"])
def test_one_call_rk4_equals_a_hand_rolled_rk4(protocol):
    """The folded/mapaccum'd step takes exactly the steps it claims (CasADi 3.8's integrator('rk') does not: its number_of_finite_elements counts steps over the whole grid)."""
    F = formation(protocol)
    x0 = F.initial_state(0, 0)
    dt, n = 1e-4, 300
    res = simulate(F, x0, dt=dt, horizon=n * dt, sample_every=10)
    ref = hand_rk4(F, x0, dt, n)[::10]
    assert res.x.shape == ref.shape
    # same operations in the same order on the same doubles: agreement to round-off
    assert np.allclose(res.x, ref, rtol=1e-12, atol=1e-14)
    assert np.allclose(res.time, np.arange(0, n + 1, 10) * dt, atol=1e-15)


def smooth_variant(protocol):
    """No saturation (bounds at 1e6 N m) and no sign terms (observer off)."""
    return formation(protocol, drone=WIDE)


@pytest.mark.parametrize("protocol", ["COM", "AUX"])
def test_agrees_with_solve_ivp_on_a_smooth_variant(protocol):
    """Against SciPy's DOP853 at tight tolerances, and RK4's observed order is 4."""
    cfg = {"COM": {}, "AUX": {"observer": False, "antisat": True}}[protocol]
    F = formation("COM" if protocol == "COM" else "AUX", drone=WIDE, **cfg)
    x0 = F.initial_state(np.full((4, 3), 0.05), 0)
    if protocol == "AUX":      # start the auxiliary states away from 0 so their dynamics matter
        x0 = F.layout.pack({"theta": F.layout.get(x0, "theta"), "xi_theta": 0.02, "xi_omega": -0.03})
    T = 0.5
    f = lambda t, x: np.array(F.rhs(x, t)[0]).ravel()  # noqa: E731
    sol = solve_ivp(f, (0, T), x0, method="DOP853", rtol=1e-12, atol=1e-14, t_eval=[T])
    assert sol.success
    exact = sol.y[:, -1]
    errs = []
    for dt in (1e-3, 5e-4):
        r = simulate(F, x0, dt=dt, horizon=T, sample_every=int(round(T / dt)))
        errs.append(np.max(np.abs(r.x[-1] - exact)))
    # dt = 5e-4: |lambda| dt = 0.25 for the fastest mode (~500 /s); RK4's global error is then
    # ~1e-6 of the state scale (0.05 rad): 1e-7 absolute holds with margin
    assert errs[1] < 1e-7
    # halving dt divides RK4's error by 2^4 = 16 (10..22 allows for the pre-asymptotic regime)
    assert 10 < errs[0] / errs[1] < 22, errs


def test_cvodes_on_the_smooth_variant_matches_rk4():
    F = smooth_variant("COM")
    x0 = F.initial_state(np.full((4, 3), 0.05), 0)
    a = simulate(F, x0, dt=1e-3, horizon=0.2, sample_every=10, method="cvodes")
    b = simulate(F, x0, dt=1e-4, horizon=0.2, sample_every=100)
    # CVODES at its default tolerances (rtol 1e-6 relative, atol 1e-8): 1e-6 on 0.05-rad states
    assert np.allclose(a.x, b.x, rtol=1e-4, atol=1e-6)


def test_cvodes_on_the_sliding_mode_loop_fails_clearly():
    F = formation("SIDO")
    with pytest.raises(IntegrationError) as e:
        simulate(F, dt=1e-3, horizon=0.02, sample_every=1, method="cvodes")
    msg = str(e.value)
    assert "cvodes" in msg and "|x|^(1/2)" in msg and "rk4" in msg


def test_decimation_keeps_samples_and_exact_aggregates():
    F = formation("IDO")
    x0 = F.initial_state(0, 0)
    fine = simulate(F, x0, dt=1e-4, horizon=0.05, sample_every=1)
    coarse = simulate(F, x0, dt=1e-4, horizon=0.05, sample_every=25)
    # identical step sequence: the samples coincide to round-off
    assert np.allclose(coarse.x, fine.x[::25], rtol=1e-12, atol=1e-15)
    a, b = coarse.aggregate, fine.aggregate
    m = len(coarse.steps_per_chunk)
    assert np.array_equal(a("track_max"), b("track_max").reshape(m, 25, 4, 3).max(axis=1))
    assert np.array_equal(a("viol_steps"), b("viol_steps").reshape(m, 25, 4, 1).sum(axis=1))
    assert np.allclose(a("track_sumsq"), b("track_sumsq").reshape(m, 25, 4, 3).sum(axis=1), rtol=1e-13)


def test_aggregates_are_the_per_step_metric_definitions():
    """With one step per interval each aggregate is the metric of that step's start state."""
    F = formation("COM")
    r = simulate(F, dt=1e-4, horizon=0.02, sample_every=1)
    s = lambda name: r.signal(name)[:-1]  # noqa: E731  signals at the step start times
    lo, hi = F.bounds()
    u = s("u_cmd")
    out = (u > hi[None]) | (u < lo[None])
    assert np.array_equal(r.aggregate("viol_axis_steps"), out.astype(float))
    assert np.array_equal(r.aggregate("viol_steps")[:, :, 0], out.any(axis=2).astype(float))
    assert np.array_equal(r.aggregate("track_max"), np.abs(s("track_err")))
    assert np.allclose(r.aggregate("cons_sumsq")[:, :, 0], s("consistency")[:, :, 0] ** 2, rtol=1e-14)
    assert np.array_equal(r.aggregate("dtilde_max"), np.abs(s("d_hat") - s("d")))
    last = np.where(out.any(axis=2), r.time[:-1, None], -1.0)
    assert np.array_equal(r.aggregate("last_viol")[:, :, 0], last)
    assert out.any(), "the start of the paper run must saturate for this test to mean something"


def test_progress_splits_the_run_without_changing_it():
    F = formation("SIDO")
    calls = []
    a = simulate(F, dt=1e-4, horizon=0.04, sample_every=10, progress=lambda f, m: calls.append(f))
    b = simulate(F, dt=1e-4, horizon=0.04, sample_every=10)
    assert calls[-1] == 1.0 and len(calls) > 1
    assert np.array_equal(a.x, b.x) and np.array_equal(a.aggregates, b.aggregates)


def test_result_round_trips_through_npz_json_and_csv(tmp_path):
    r = simulate(formation("SIDO"), dt=1e-4, horizon=0.01, sample_every=10, meta={"scenario": "t"})
    npz, js = r.save(tmp_path / "run")
    back = SimulationResult.load(tmp_path / "run")
    for k in ("time", "x", "signals", "aggregates", "steps_per_chunk"):
        assert np.array_equal(getattr(back, k), getattr(r, k))
    assert back.layout == r.layout and back.signal_layout == r.signal_layout
    assert back.meta["protocol"] == "SIDO" and back.meta["scenario"] == "t"
    assert np.array_equal(back["u_cmd[2].roll"], r.signal("u_cmd")[:, 1, 0])
    doc = json.loads(js.read_text())
    assert doc["arrays"]["x"][0] == "theta[1].roll"
    csv = r.to_csv(tmp_path / "run.csv")
    header = csv.read_text().splitlines()[0].split(",")
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert header[0] == "time [s]" and header[1] == "theta[1].roll [rad]"     # units in the names
    assert np.array_equal(data[:, header.index("theta[3].yaw [rad]")], r["theta[3].yaw"])   # %.17g is exact
    assert not list(tmp_path.glob("*.tmp"))


def test_load_reports_missing_or_foreign_files(tmp_path):
    with pytest.raises(ResultFileError, match="missing"):
        SimulationResult.load(tmp_path / "nothing")
    r = simulate(formation("COM"), dt=1e-4, horizon=0.001, sample_every=1)
    r.save(tmp_path / "x")
    (tmp_path / "x.json").write_text('{"format": "other"}')
    with pytest.raises(ResultFileError, match="symform-result"):
        SimulationResult.load(tmp_path / "x")


@pytest.mark.parametrize("kwargs, words", [
    (dict(dt=0.0, horizon=1.0), "dt: expected a positive finite number"),
    (dict(dt=-1e-3, horizon=1.0), "dt"),
    (dict(dt=float("nan"), horizon=1.0), "dt"),
    (dict(dt=1e-3, horizon=1e-4), "no larger than the horizon"),
    (dict(dt=3e-4, horizon=1e-3), "whole number of steps"),
    (dict(dt=1e-4, horizon=1e-3, sample_every=3), "a divisor of the number of steps (10)"),
    (dict(dt=1e-4, horizon=1e-3, sample_every=0), "positive integer"),
    (dict(dt=1e-4, horizon=1e-3, method="ode45"), "method: expected one of"),
])
def test_bad_time_grids_are_refused(kwargs, words):
    with pytest.raises(ParameterError) as e:
        simulate(formation("COM"), **kwargs)
    assert words in str(e.value)


def test_bad_initial_states_are_refused():
    F = formation("COM")
    with pytest.raises(ParameterError, match="length 24"):
        simulate(F, np.zeros(5), dt=1e-4, horizon=1e-3)
    x0 = np.zeros(24)
    x0[F.layout.index(3, "omega", "yaw")] = np.nan
    with pytest.raises(ParameterError, match=r"omega\[3\].yaw = nan"):
        simulate(F, x0, dt=1e-4, horizon=1e-3)


def test_divergence_names_time_and_signal_and_keeps_what_was_computed():
    """dt = 1e-2 with K = 500: |lambda| dt ~ 5 > 2.8, outside RK4's stability region."""
    F = formation("COM", drone=WIDE)
    with pytest.raises(IntegrationError) as e, pytest.warns(StabilityWarning, match="exceeds the stability limit"):
        simulate(F, F.initial_state(0.1, 0), dt=1e-2, horizon=5.0, sample_every=1)
    msg = str(e.value)
    assert "diverged" in msg and "t = " in msg and "[" in msg and "smaller dt" in msg
    part = e.value.result
    assert part is not None and np.all(np.isfinite(part.x)) and part.meta["truncated"]


def test_metrics_window_is_aligned_and_validated():
    r = simulate(formation("COM"), dt=1e-4, horizon=0.02, sample_every=10)
    m = metrics.compute(r, window_start=0.0123)
    assert m.window == pytest.approx((0.013, 0.02))          # next stored-sample boundary
    with pytest.raises(ParameterError, match="window_start"):
        metrics.compute(r, window_start=0.5)
    with pytest.raises(ParameterError, match="dtilde_threshold"):
        metrics.compute(r, dtilde_threshold=-1)
    d = m.to_dict()
    assert set(d["drones"]) == {"1", "2", "3", "4"}


def test_scenario_run_uses_its_initial_conditions():
    sc = scenario.paper().with_sim(horizon=0.002, sample_every=1)
    sc = sc.with_(theta0=np.full((4, 3), 0.01))
    F = sc.formation("COM")
    r = simulate(F, F.initial_state(sc.theta0, sc.omega0), dt=sc.sim.dt, horizon=sc.sim.horizon)
    assert np.all(r.state("theta")[0] == 0.01)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_fork_while_another_thread_holds_the_vm_lock_gives_the_child_a_free_lock():
    """A process pool forking while a thread runs a VM simulation must not hand its workers a held lock."""
    import threading

    held, done = threading.Event(), threading.Event()

    def hold():
        with sim_mod.VM_LOCK:
            held.set()
            done.wait()

    t = threading.Thread(target=hold)
    t.start()
    held.wait()
    try:
        pid = os.fork()
        if pid == 0:                                    # the child: the holder thread does not exist here
            # 10 s is a deadlock guard, not a timing assumption: a free lock is taken at once
            os._exit(0 if sim_mod.VM_LOCK.acquire(timeout=10) else 1)
        _, status = os.waitpid(pid, 0)
    finally:
        done.set()
        t.join()
    assert os.waitstatus_to_exitcode(status) == 0, "the forked child found VM_LOCK held by a thread it does not have"
