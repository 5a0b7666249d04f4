"""Faults in flight (symform.faults): each fault changes the dynamics as intended, and only as intended.

References are independent of the fault machinery where possible: the fault-free
:class:`~symform.closedloop.Formation` on the graph a fault leaves (a Python-stepped RK4 over
its right-hand side, switching between formations at the fault's step), the model's own
equations for the applied torque, and the stored samples themselves (delay, noise).

Tolerances. The fault path evaluates the same equations as the fault-free one in another
order (time-varying weights are kernel inputs, not folded constants), so trajectories agree to
round-off, not bit for bit: over <= 150 steps of states up to ~5e3 in magnitude we allow
``rtol = 1e-10, atol = 1e-13`` (measured: ~2e-17 absolute). Copies (delay line, selected
weights) are exact and compared with ``==``.
"""
from __future__ import annotations

import hashlib
import warnings

import numpy as np
import pytest

from conftest import hand_rk4
from symform import faults as fl
from symform import graph, metrics, native, native_step, scenario
from symform.metrics import agg_block
from symform.closedloop import Formation
from symform.errors import IntegrationError, ParameterError, ScenarioError
from symform.faults import ActuatorFault, Delay, LinkLoss, Noise, Switch, UnreachableWarning
from symform.simulate import simulate

SC = scenario.paper()
DT = 1e-4
TH0 = 0.02                                        # rad: a start away from the leader, so errors are not 0
no_unreachable_warning = pytest.mark.filterwarnings("ignore::symform.faults.UnreachableWarning")
needs_cc = pytest.mark.skipif(not native.available(), reason="no C compiler: the compiled path cannot be tested")


def formation(faults=(), protocol="SIDO", topology=None):
    return Formation(topology or SC.topology, SC.drones, SC.gains, SC.leader, SC.disturbance,
                     SC.protocol(protocol), SC.differentiator, faults=faults)


def rk4(rhs_of_step, x0, n, dt=DT):
    """Hand-rolled RK4 stepping from Python; ``rhs_of_step(k)`` is the CasADi rhs used for step k."""
    return hand_rk4(None, x0, dt, n, rhs_of_step)


def close(a, b):
    """Round-off agreement of two trajectories (see the module docstring for the tolerance)."""
    return np.allclose(a, b, rtol=1e-10, atol=1e-13)


# ====================================================================== no faults: nothing changed
#: SHA-256 of the stored arrays of 300-step runs, recorded with the code as it was before faults
#: existed (x0: Theta = 0.02, Omega = -0.01 on every drone and axis; dt = 1e-4, a sample every 10
#: steps). They hold on this platform's libm; on another one a last-bit difference in sin() would
#: change them, and the comparison would have to be against a run of the old code there.
DIGESTS = {
    ("paper", "SIDO"): ("bddb043f8204bf21482b0f2387744553b25a8990e95d4bb0167d05ddf6743718",
                        "5eda310b6594d2240d86e77dd66e03c4f17c8f95b8afd20108880b835727d8f4",
                        "5025bffe40d6bd3cfece1ba57cd7560449e72aa7e2f894894105163d1e809018"),
    ("paper", "IDO"): ("168f620c878daa75b89a0290fd5e82d343a616e77ec274bfe3b3a46519fc0e57",
                       "18535a882e314b52cde0e0f88e955cd64f0ae738343366f3802ffea81fc0c6a7",
                       "5a4c8b901bd383687d132c1ea34a17407721fa4c214f8276fbc3caa47742d9fd"),
    ("paper", "COM"): ("108cfcf6872a773e8f8eb305cb7cdabe53e58014d0889aad18c1cd6e7c1dc81c",
                       "8d12e79a52b5a0892f5d6f87a8f29da568d7a331097720a83a0688fe7a005ea7",
                       "99a37bafa0b8807972612345cc4479b61a15693150702388d5e8637156c50092"),
    ("ring", "SIDO"): ("bbf223ac2f540c5f2197d679e697cd109cc986462af430fa18f630d141de7510",
                       "be28db910050cf4271ee73ab71b2dd40235e57e21e6cca8ca9a9350a1c632bd6",
                       "b04544fbbbc4f9dc8ca8e1a7e36172905e19ccb844cb4225520e084f847a0b02"),
}


@pytest.mark.parametrize("backend", ["vm", pytest.param("native", marks=needs_cc)])
@pytest.mark.parametrize("topo, protocol", list(DIGESTS))
def test_without_faults_results_are_bit_identical_to_before(topo, protocol, backend):
    sc = SC if topo == "paper" else SC.with_(topology=graph.ring(4))
    F = sc.formation(protocol)
    assert F.faults is None and "u_applied" not in F.signal_layout.block
    x0 = F.initial_state(np.full((4, 3), TH0), np.full((4, 3), -0.01))
    r = simulate(F, x0, dt=DT, horizon=0.03, sample_every=10, backend=backend)
    got = tuple(hashlib.sha256(np.ascontiguousarray(getattr(r, k)).tobytes()).hexdigest()
                for k in ("x", "signals", "aggregates"))
    if backend == "native" and native_step.unsupported(F, "rk4") is None:
        # The compiled path is symform.native_step here: the trajectory and signals are the
        # pre-fault bits; of the aggregates only cons_sumsq moves, by a few ulp: the flat SX
        # chunk the digests were recorded with folded sq(sqrt(s)) into s, native_step squares
        # the consistency it computed (as the mapped CasADi chunk does, bit for bit).
        assert got[:2] == DIGESTS[(topo, protocol)][:2], f"expected the pre-fault x, signals digests, received {got}"
        ref = simulate(F, x0, dt=DT, horizon=0.03, sample_every=10, backend="vm").aggregates
        ab = agg_block(F.signal_layout.block)
        cons = np.zeros(ab.size, dtype=bool)
        cons[ab.slice("cons_sumsq")] = True
        cons = np.tile(cons, F.n)
        assert np.array_equal(r.aggregates[:, ~cons], ref[:, ~cons])
        assert np.allclose(r.aggregates[:, cons], ref[:, cons], rtol=1e-15, atol=0)      # a few ulp
        return
    assert got == DIGESTS[(topo, protocol)], "expected the pre-fault digests (x, signals, aggregates), received " \
                                             f"{got}"


def test_a_neutral_fault_follows_the_fault_free_trajectory():
    """Effectiveness 1 changes nothing: the fault path reduces to the fault-free law (to round-off)."""
    F = formation((ActuatorFault(drone=2, axis="yaw", effectiveness=1.0, start=0.0),))
    F0 = formation()
    x0 = F0.initial_state(np.full((4, 3), TH0), 0)
    assert np.array_equal(F.initial_state(np.full((4, 3), TH0), 0), x0)
    a = simulate(F, x0, dt=DT, horizon=0.01, sample_every=10, backend="vm")
    b = simulate(F0, x0, dt=DT, horizon=0.01, sample_every=10, backend="vm")
    assert close(a.x, b.x)
    for name in ("u_cmd", "e_theta", "d_hat", "track_err", "consistency"):
        assert np.allclose(a.signal(name), b.signal(name), rtol=1e-10, atol=1e-13), name


# ====================================================================== link loss, switch
@pytest.mark.parametrize("protocol", ["SIDO", "COM"])
def test_link_loss_is_the_reduced_graph_while_it_lasts(protocol):
    """2 -> 3 lost on [5, 10) ms: the fault-free formation on the graph without it, then the full graph again."""
    F = formation((LinkLoss(edge=(2, 3), start=0.005, end=0.010),), protocol)
    full = formation((), protocol)
    reduced = formation((), protocol, graph.from_edges([(0, 1), (1, 2), (1, 3), (2, 4), (3, 4)], 4))
    x0 = F.initial_state(np.full((4, 3), TH0), 0)
    r = simulate(F, x0, dt=DT, horizon=0.015, sample_every=1, backend="vm")
    ref = rk4(lambda k: reduced.rhs if 50 <= k < 100 else full.rhs, x0, 150)
    assert close(r.x, ref)
    # what drone 3 received: only drone 1's attitude during the loss (a_31 = 1), both before and after
    s3 = r.signal("s_theta")[:, 2]
    th = r.state("theta")
    assert np.array_equal(s3[50:100], th[50:100, 0])
    assert np.allclose(s3[:50], th[:50, 0] + th[:50, 1], rtol=0, atol=1e-17)   # one rounding of a sum


def test_switching_topology_follows_each_graph_in_turn():
    """At 5 ms the paper graph becomes a chain; at 10 ms a graph with a cycle (Jacobi on the union)."""
    chain = [(0, 1), (1, 2), (2, 3), (3, 4)]
    cyclic = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 2)]
    F = formation((Switch(at=0.005, edges=chain), Switch(at=0.010, edges=cyclic)), "COM")
    assert F.loop_method == "jacobi"                          # the union of the three graphs has a cycle
    rhs = [formation((), "COM").rhs, formation((), "COM", graph.from_edges(chain, 4)).rhs,
           formation((), "COM", graph.from_edges(cyclic, 4)).rhs]
    x0 = F.initial_state(np.full((4, 3), TH0), 0)
    r = simulate(F, x0, dt=DT, horizon=0.015, sample_every=1, backend="vm")
    ref = rk4(lambda k: rhs[0 if k < 50 else 1 if k < 100 else 2], x0, 150)
    # the Jacobi sweeps stop at a residual of 1e-15 relative: one more rounding than the fixed point
    assert np.allclose(r.x, ref, rtol=1e-9, atol=1e-12)
    assert float(np.max(r.signal("loop_residual"))) < 1e-12


# ====================================================================== actuator
@pytest.mark.parametrize("protocol", ["SIDO", "COM"])
def test_actuator_fault_scales_the_applied_torque_on_one_axis_only(protocol):
    """Drone 4 (no follower listens to it), roll at 0.3 from 4 ms: Omega' gets G (0.3 - 1) sat(U) more."""
    eff, k0 = 0.3, 40
    F = formation((ActuatorFault(drone=4, axis="roll", effectiveness=eff, start=k0 * DT),), protocol)
    nominal = formation((), protocol)
    x0 = F.initial_state(np.full((4, 3), TH0), 0)
    r = simulate(F, x0, dt=DT, horizon=0.01, sample_every=1, backend="vm")
    u_sat, u_app = r.signal("u_sat"), r.signal("u_applied")
    assert np.array_equal(u_app[:k0], u_sat[:k0])                      # before the fault: all applied
    assert np.array_equal(u_app[k0:, 3, 0], eff * u_sat[k0:, 3, 0])    # the faulty axis
    assert np.array_equal(u_app[k0:, 3, 1:], u_sat[k0:, 3, 1:])        # its other axes
    assert np.array_equal(u_app[:, :3], u_sat[:, :3])                  # the other drones
    assert np.max(np.abs(u_sat[k0:, 3, 0])) > 1e-3                     # the fault had something to act on
    lay = nominal.signal_layout
    J = SC.drones[3].inertia

    def faulty_rhs(x, t):                          # the plant from the fault-free rhs: independent of fl
        xdot, sig = (np.array(v).ravel() for v in nominal.rhs(x, t))
        u = lay.get(sig, "u_sat")[3, 0]
        xdot[nominal.layout.index(4, "omega", "roll")] += (eff - 1.0) * u / J[0]
        return xdot, sig

    ref = rk4(lambda k: nominal.rhs if k < k0 else faulty_rhs, x0, 100)
    assert close(r.x, ref)


# ====================================================================== noise
NOISE = Noise(attitude_std=1e-4, rate_std=1e-3, seed=7)


def test_noise_is_what_the_law_measures_with_the_stated_statistics():
    F = formation((NOISE,), "COM")
    x0 = F.initial_state(np.full((4, 3), TH0), 0)
    r = simulate(F, x0, dt=DT, horizon=0.2, sample_every=1, backend="vm")      # 2001 samples
    n_th = r.signal("theta_meas") - r.state("theta")
    n_om = r.signal("omega_meas") - r.state("omega")
    for n, std in ((n_th, NOISE.attitude_std), (n_om, NOISE.rate_std)):
        count = n.size                                             # 2001 x 4 x 3 = 24012 samples
        # the sample std of N Gaussians has a relative standard error 1/sqrt(2N) = 0.46 %: 3 % is > 6 sigma
        assert abs(np.std(n) / std - 1) < 0.03, np.std(n)
        # the mean's standard error is std/sqrt(N): 5 of them
        assert abs(np.mean(n)) < 5 * std / np.sqrt(count)
        # white at the step rate: lag-1 correlation within 5/sqrt(N)
        flat = n.reshape(len(n), -1)
        lag = np.corrcoef(flat[:-1].ravel(), flat[1:].ravel())[0, 1]
        assert abs(lag) < 5 / np.sqrt(count)
    # the same draws as the NumPy transcription of the hash (Box-Muller's libm may differ in the last bit)
    ref_th, ref_om = fl.noise_samples(NOISE, np.arange(len(r.time)), 4)
    assert np.allclose(n_th, ref_th, rtol=0, atol=1e-15) and np.allclose(n_om, ref_om, rtol=0, atol=1e-14)
    # the law used the measurement: drone 1 (pinned, no follower neighbours) has E~_theta = Theta_m - Theta_0
    e1 = r.signal("e_theta")[:, 0]
    assert np.allclose(e1, r.signal("theta_meas")[:, 0] - r.signal("theta0"), rtol=0, atol=1e-16)
    # and so did its neighbours: drone 2 received drone 1's measured attitude
    assert np.array_equal(r.signal("s_theta")[:, 1], r.signal("theta_meas")[:, 0])
    # the plant is exact: Theta' = Omega (true), so the noise does not enter the attitude directly
    assert np.max(np.abs(np.diff(r.state("theta"), axis=0))) < 1e-3


def test_noise_is_reproducible_and_seeded():
    x0 = formation((), "COM").initial_state(np.full((4, 3), TH0), 0)
    runs = [simulate(formation((n,), "COM"), x0, dt=DT, horizon=0.01, sample_every=10, backend="vm")
            for n in (NOISE, NOISE, Noise(attitude_std=1e-4, rate_std=1e-3, seed=8))]
    assert np.array_equal(runs[0].x, runs[1].x) and np.array_equal(runs[0].signals, runs[1].signals)
    assert not np.array_equal(runs[0].x, runs[2].x)


@needs_cc
def test_faults_compiled_equal_vm_bit_for_bit():
    """Noise, a delay and a link loss at once: the C and the VM compute the same doubles."""
    F = formation((NOISE, Delay(seconds=5 * DT), LinkLoss(edge=(1, 3), start=0.002, end=0.004)))
    x0 = F.initial_state(np.full((4, 3), TH0), 0)
    a = simulate(F, x0, dt=DT, horizon=0.006, sample_every=10, backend="native")
    b = simulate(F, x0, dt=DT, horizon=0.006, sample_every=10, backend="vm")
    assert a.meta["backend"] == "native" and b.meta["backend"] == "vm"
    for name in ("x", "signals", "aggregates"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


# ====================================================================== delay
def test_delay_hands_on_the_senders_data_d_steps_late():
    d = 7
    F = formation((Delay(seconds=d * DT),))
    assert F.loop_method == "delayed"
    x0 = F.initial_state(np.full((4, 3), TH0), np.full((4, 3), 0.01))
    r = simulate(F, x0, dt=DT, horizon=0.005, sample_every=1, backend="vm")
    th, om = r.state("theta"), r.state("omega")
    s_th, s_om = r.signal("s_theta"), r.signal("s_omega")
    # drone 2 receives from drone 1 only (a_21 = 1): its sums are drone 1's state d steps earlier, exactly
    assert np.array_equal(s_th[d:, 1], th[:-d, 0]) and np.array_equal(s_om[d:, 1], om[:-d, 0])
    # before t = d dt: drone 1 "at rest at its initial state"
    assert np.array_equal(s_th[:d, 1], np.broadcast_to(th[0, 0], (d, 3)))
    # drone 3 receives from 1 and 2: their sum, d steps late (one rounding)
    assert np.allclose(s_th[d:, 2], th[:-d, 0] + th[:-d, 1], rtol=0, atol=1e-17)
    # the leader's data are not delayed: drone 1 (pinned) sees Theta_0(t): E~ = Theta_1 - Theta_0 - xi
    e1 = r.signal("e_theta")[:, 0]
    assert np.allclose(e1, th[:, 0] - r.signal("theta0") - r.signal("xi_theta")[:, 0], rtol=0, atol=1e-16)


# ====================================================================== unreachable followers
def test_unreachable_followers_are_detected_and_the_run_goes_on():
    """1 -> 2 and 3 -> 4 lost at 2 ms: drone 2 receives from nobody (it holds), drone 4 only from 2."""
    faults = (LinkLoss(edge=(1, 2), start=0.002), LinkLoss(edge=(3, 4), start=0.002))
    with pytest.warns(UnreachableWarning, match=r"follower\(s\) 2, 4 unreachable from the leader from 0.002 s"):
        F = formation(faults, "COM")
    assert F.faults.unreachable() == [{"start": 0.002, "end": None, "drones": [2, 4], "isolated": [2]}]
    x0 = F.initial_state(0.0, 0.0)                       # the paper's start: on the leader
    r = simulate(F, x0, dt=DT, horizon=0.1, sample_every=10, backend="vm")
    assert r.time[-1] == pytest.approx(0.1) and np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.signals))
    assert r.meta["faults"]["unreachable"] == [{"start": 0.002, "end": 0.1, "drones": [2, 4], "isolated": [2]}]
    iso = r.signal("isolated")[:, :, 0]
    assert np.array_equal(iso[:, 1], (r.time >= 0.002).astype(float)) and not iso[:, [0, 2, 3]].any()
    th, th0 = r.state("theta"), r.signal("theta0")
    k = int(np.searchsorted(r.time, 0.002))
    leader_moved = np.abs(th0[-1] - th0[k]).max()                       # ~0.01 rad
    # drone 2 holds the attitude it had at the loss (to 1 % of what the leader did meanwhile) ...
    assert np.abs(th[k:, 1] - th[k, 1]).max() < 0.01 * leader_moved
    # ... drone 4 follows drone 2, not the leader ...
    assert np.abs(th[-1, 3] - th[-1, 1]).max() < 0.01 * np.abs(th[-1, 3] - th0[-1]).max()
    # ... drone 1 still tracks the leader (error 1 % of the cut-off drones') ...
    track = np.abs(r.signal("track_err")[-1])
    assert track[0].max() < 0.01 * track[[1, 3]].min()
    # ... and drone 3, which hears 1 and 2, settles between them (E~ = 2 Theta_3 - Theta_1 - Theta_2 -> 0)
    assert np.abs(th[-1, 2] - (th[-1, 0] + th[-1, 1]) / 2).max() < 0.01 * track[2].max()


@no_unreachable_warning
def test_losing_the_leader_leaves_every_drone_finite():
    """leader -> 1 lost: every follower unreachable, drone 1 isolated (c_1 = 0); no division by zero."""
    F = formation((LinkLoss(edge=(0, 1), start=0.001),), "IDO")
    assert F.faults.modes[1].unreachable == (0, 1, 2, 3) and F.faults.modes[1].isolated == (0,)
    r = simulate(F, F.initial_state(np.full((4, 3), TH0), 0), dt=DT, horizon=0.01, sample_every=10, backend="vm")
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.signals))


# ====================================================================== envelope, divergence
@pytest.mark.parametrize("backend", ["vm", pytest.param("native", marks=needs_cc)])
def test_leaving_the_envelope_stops_the_run_naming_time_drone_and_signal(backend):
    """The leader's 0.2 sin(0.5 t) passes 0.005 rad at t ~ 0.05 s: every drone follows it out."""
    F = formation((), "COM")
    x0 = F.initial_state(0.0, 0.0)
    with pytest.raises(IntegrationError) as e:
        simulate(F, x0, dt=DT, horizon=1.0, sample_every=10, backend=backend, envelope={"theta": 0.005})
    msg = str(e.value)
    part = e.value.result
    t_left = float(msg.split("left the envelope at t = ")[1].split(" s")[0])
    assert 0.04 < t_left < 0.07, msg
    assert "drone " in msg and "signal theta." in msg and "envelope |theta| <= 0.005 rad" in msg
    value = float(msg.split(" = ")[2].split(" rad")[0])
    assert abs(value) > 0.005
    # the truncated result ends with the sample at the end of the interval where it left, and no later
    assert part.meta["truncated"] and part.time[-1] == pytest.approx(np.ceil(t_left / 1e-3) * 1e-3, abs=1e-12)
    assert np.abs(part.state("theta")[:-1]).max() <= 0.005          # checked every step: inside before
    assert np.all(np.isfinite(part.x))


def test_envelope_is_checked_on_the_initial_state_and_validated():
    F = formation((), "COM")
    with pytest.raises(ParameterError, match=r"x0: expected an initial state inside the envelope \|omega\| <= 1 "
                                             r"rad/s, received drone 1 omega.roll = 2"):
        simulate(F, F.initial_state(0, 2.0), dt=DT, horizon=0.001, envelope={"omega": 1.0})
    with pytest.raises(ParameterError, match=r"envelope.theta: expected a positive finite bound"):
        simulate(F, dt=DT, horizon=0.001, envelope={"theta": -1.0})
    with pytest.raises(ParameterError, match="envelope: expected an Envelope or a dict"):
        simulate(F, dt=DT, horizon=0.001, envelope={"phi": 1.0})


def test_divergence_names_the_drone_and_the_signal():
    from symform import law, model, observer

    wide = model.DroneParams(inertia=[6.23e-3, 6.23e-3, 1.12e-3], u_lower=[-1e6] * 3, u_upper=[1e6] * 3)
    F = Formation(graph.paper_default(), wide, law.PAPER_GAINS, model.PAPER_LEADER, model.PAPER_DISTURBANCE,
                  law.PROTOCOLS["COM"], observer.PAPER_DIFFERENTIATOR)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                    # the StabilityWarning of dt = 1e-2
        with pytest.raises(IntegrationError) as e:
            simulate(F, F.initial_state(0.1, 0), dt=1e-2, horizon=5.0, sample_every=1)
    msg = str(e.value)
    assert "diverged" in msg and "first in drone " in msg and ", signal " in msg and "exc.result holds" in msg
    assert np.all(np.isfinite(e.value.result.x))


@no_unreachable_warning
def test_faults_need_a_fixed_step_and_fault_times_on_the_grid():
    F = formation((LinkLoss(edge=(1, 3), start=0.0015),))
    with pytest.raises(ParameterError, match=r"dt: expected a step that divides every fault time \(here 0.0015 s\)"):
        simulate(F, dt=1e-3, horizon=0.01)
    with pytest.raises(ParameterError, match="method: expected a fixed-step method"):
        simulate(F, dt=1e-4, horizon=0.01, method="cvodes")
    with pytest.raises(ParameterError, match="faults: expected a sequence of faults"):
        formation("link_loss")


# ====================================================================== TOML
ALL_KINDS = """
name = "all kinds"
[simulation]
horizon = 0.02
envelope = {theta = 1.0, omega = 50.0}
[[faults]]
kind = "link_loss"
edge = [1, 2]
start = 0.005
end = 0.01
[[faults]]
kind = "switch"
at = 0.015
edges = [[0, 1], [1, 2], [2, 3], [3, 4, 0.5]]
[[faults]]
kind = "delay"
seconds = 0.001
[[faults]]
kind = "actuator"
drone = 2
axis = "yaw"
effectiveness = 0.3
start = 0.002
[[faults]]
kind = "noise"
attitude_std = 1e-4
rate_std = 1e-3
seed = 3
"""


def test_every_fault_kind_reads_from_toml_and_writes_back():
    sc = scenario.loads(ALL_KINDS)
    assert [f.kind for f in sc.faults] == ["link_loss", "switch", "delay", "actuator", "noise"]
    assert sc.faults[0] == LinkLoss(edge=(1, 2), start=0.005, end=0.01)
    assert sc.faults[1].edges == ((0, 1, 1.0), (1, 2, 1.0), (2, 3, 1.0), (3, 4, 0.5))
    assert sc.faults[3] == ActuatorFault(drone=2, axis="yaw", effectiveness=0.3, start=0.002)
    assert sc.sim.envelope.theta == 1.0 and sc.sim.envelope.omega == 50.0
    text = scenario.dumps(sc)
    assert "[[faults]]" in text and "envelope = {theta = 1.0, omega = 50.0}" in text
    assert scenario.loads(text) == sc and scenario.dumps(scenario.loads(text)) == text
    assert "[[faults]]" not in scenario.dumps(SC) and "envelope" not in scenario.dumps(SC)


@pytest.mark.parametrize("path", sorted((scenario.Path(__file__).resolve().parents[1] / "analysis" / "faults")
                                        .glob("*.toml")), ids=lambda p: p.stem)
def test_the_analysis_fault_scenarios_load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableWarning)
        sc = scenario.load(path)
    assert sc.faults and sc.sim.horizon == 20.0 and sc.sim.envelope is not None
    assert scenario.loads(sc.to_toml()) == sc


def doc(faults: str = "", sim: str = "", top: str = "") -> str:
    """A scenario file: top-level keys, a 0.02 s [simulation] (plus ``sim``), then the fault tables."""
    return f"{top}\n[simulation]\nhorizon = 0.02\n{sim}\n{faults}\n"


BAD = [
    ("kind", doc('[[faults]]\nkind = "linkloss"'), ["faults[1].kind", "'link_loss'", "received 'linkloss'"]),
    ("unknown-key", doc('[[faults]]\nkind = "delay"\nseconds = 0.001\ncolour = 1'),
     ["faults[1].colour", "seconds", "unknown key 'colour'"]),
    ("missing", doc('[[faults]]\nkind = "link_loss"\nedge = [1, 2]'), ["faults[1].start", "required", "nothing"]),
    ("type", doc('[[faults]]\nkind = "noise"\nattitude_std = "big"'), ["faults[1].attitude_std", "'big'"]),
    ("horizon", doc('[[faults]]\nkind = "link_loss"\nedge = [1, 2]\nstart = 0.5'),
     ["faults[1].start", "[0, 0.02) s (the horizon)", "0.5"]),
    ("end-before-start", doc('[[faults]]\nkind = "link_loss"\nedge = [1, 2]\nstart = 0.01\nend = 0.005'),
     ["faults[1].end", "after start = 0.01 s", "0.005"]),
    ("grid", doc('[[faults]]\nkind = "actuator"\ndrone = 1\naxis = "roll"\neffectiveness = 0.5\nstart = 0.00015'),
     ["faults[1].start", "whole number of steps of dt = 0.0001 s", "0.00015"]),
    ("drone", doc('[[faults]]\nkind = "actuator"\ndrone = 7\naxis = "roll"\neffectiveness = 0.5'),
     ["faults[1].drone", "between 1 and N = 4", "7"]),
    ("axis", doc('[[faults]]\nkind = "actuator"\ndrone = 1\naxis = "x"\neffectiveness = 0.5'),
     ["faults[1].axis", "'roll'", "'x'"]),
    ("effectiveness", doc('[[faults]]\nkind = "actuator"\ndrone = 1\naxis = "roll"\neffectiveness = 1.5'),
     ["faults[1].effectiveness", "[0, 1]", "1.5"]),
    ("edge-absent", doc('[[faults]]\nkind = "link_loss"\nedge = [4, 1]\nstart = 0.0'),
     ["faults[1].edge", "an edge of the graph", "4→1, which is not in it"]),
    ("edge-drone", doc('[[faults]]\nkind = "link_loss"\nedge = [1, 9]\nstart = 0.0'),
     ["faults[1].edge", "between 1 and N = 4", "[1, 9]"]),
    ("switch-edge", doc('[[faults]]\nkind = "switch"\nat = 0.01\nedges = [[0, 1], [2, 2], [3, 8]]'),
     ["faults[1].edges[1]", "source != target", "faults[1].edges[2]", "[3, 8]"]),
    ("two-delays", doc('[[faults]]\nkind = "delay"\nseconds = 0.001\n[[faults]]\nkind = "delay"\nseconds = 0.002'),
     ["faults: expected at most one delay fault, received 2"]),
    ("silent-noise", doc('[[faults]]\nkind = "noise"'), ["faults[1]: expected attitude_std or rate_std > 0"]),
    ("seed", doc('[[faults]]\nkind = "noise"\nrate_std = 1e-3\nseed = -1'), ["faults[1].seed", "[0, 2^31)", "-1"]),
    ("cvodes", doc('[[faults]]\nkind = "delay"\nseconds = 0.001', sim='method = "cvodes"'),
     ["simulation.method", "a fixed-step method"]),
    ("not-tables", doc(top="faults = 3"), ["faults: expected an array of tables", "int"]),
    ("envelope", doc(sim="envelope = {theta = -1, omegaa = 2}"),
     ["simulation.envelope.theta", "positive finite bound", "simulation.envelope.omegaa", "unknown key"]),
]


@pytest.mark.parametrize("text, fragments", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_faults_are_reported_by_field(text, fragments):
    with pytest.raises(ScenarioError) as e:
        scenario.loads(text)
    msg = str(e.value)
    for frag in fragments:
        assert frag in msg, f"expected {frag!r} in the message, received:\n{msg}"


def test_every_problem_of_every_fault_in_one_error():
    tables = [b[1][b[1].index("[[faults]]"):] for b in BAD[4:13]]
    with pytest.raises(ScenarioError) as e:
        scenario.loads(doc("\n".join(tables)))
    msg = str(e.value)
    for k, b in enumerate(BAD[4:13]):
        assert f"faults[{k + 1}]" in msg, f"faults[{k + 1}] ({b[0]}) missing from:\n{msg}"


def test_python_faults_validate_on_construction():
    with pytest.raises(ScenarioError) as e:
        LinkLoss(edge=(2, 2), start=-1.0)
    msg = str(e.value)
    assert "link_loss.edge: expected source != target" in msg and "link_loss.start: expected a time >= 0" in msg
    with pytest.raises(ScenarioError, match=r"(?s)scenario 'paper' .*faults\[1\].drone: expected a drone number "
                                            r"between 1 and N = 4, received 5"):
        SC.with_(faults=(ActuatorFault(drone=5, axis="roll", effectiveness=0.5),))


# ====================================================================== metrics window, study
def test_metrics_window_end_restricts_the_window():
    r = simulate(formation((), "COM"), dt=DT, horizon=0.02, sample_every=10, backend="vm")
    whole = metrics.compute(r, 0.005)
    same = metrics.compute(r, 0.005, window_end=0.02)
    part = metrics.compute(r, 0.005, window_end=0.0101)
    assert same == whole and part.window == pytest.approx((0.005, 0.011))
    track = r.aggregate("track_max")                           # (chunks, N, 3), per-step maxima of each chunk
    assert part.drone(2).tracking_error_max == tuple(track[5:11, 1].max(axis=0))
    with pytest.raises(ParameterError, match="window_end"):
        metrics.compute(r, 0.005, window_end=0.004)


def test_run_protocols_hands_failed_runs_to_on_error():
    from symform.study import run_protocols

    sc = SC.with_sim(horizon=0.5, envelope={"theta": 0.005}).with_(protocols=(SC.protocol("COM"),))
    failed, done = {}, []
    runs = run_protocols(sc, backend="vm", on_error=lambda n, exc: failed.__setitem__(n, exc), on_done=done.append)
    assert runs == {} and done == [] and list(failed) == ["COM"]
    assert "left the envelope" in str(failed["COM"]) and failed["COM"].result.time[-1] < 0.5


# ====================================================================== reports
def test_symform_report_of_a_fault_scenario_has_a_faults_section(tmp_path):
    from symform.report import paper

    sc = scenario.loads(doc('[[faults]]\nkind = "link_loss"\nedge = [1, 2]\nstart = 0.005',
                            top='protocols = ["SIDO", "COM"]'))
    with pytest.warns(UnreachableWarning):
        files = paper.build(sc, tmp_path, progress=None, realisable=False, step_check_runs=False, verify=False)
    md = files.markdown.read_text()
    assert "## Faults" in md and "link drone 1 → drone 2 lost from 0.005 s (not restored)" in md
    assert "follower(s) 2 unreachable from the leader from 0.005 s to 0.02 s" in md
    assert (tmp_path / "faults.png").stat().st_size > 1000
    measured = __import__("json").loads(files.metrics.read_text())["faults"]
    assert set(measured["protocols"]) == {"SIDO", "COM"} and measured["window"] == [0.005, 0.02]
    assert all(e["applied_within_bounds"] for e in measured["protocols"].values())


def test_analysis_faults_quick_writes_the_report(tmp_path):
    import importlib.util
    import json

    path = scenario.Path(__file__).resolve().parents[1] / "analysis" / "faults.py"
    spec = importlib.util.spec_from_file_location("analysis_faults", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableWarning)
        assert mod.main(["--quick", "--out", str(tmp_path)]) == 0
    md = (tmp_path / "report.md").read_text()
    doc = json.loads((tmp_path / "metrics.json").read_text())["faults"]
    kinds = {p.stem for p in path.parent.joinpath("faults").glob("*.toml")}
    assert set(doc) == kinds and len(kinds) == 6
    for key, d in doc.items():
        assert f"`{key}`" in md and (tmp_path / f"{key}.png").exists()
        assert set(d["protocols"]) == {"SIDO", "IDO", "COM"}
        for e in d["protocols"].values():
            assert e["tracking_error_max"] > 0 and "fault_free" in e
            assert e.get("applied_within_bounds") is True
    assert doc["unreachable"]["unreachable"] == [{"start": 0.125, "end": 0.5, "drones": [2, 4], "isolated": [2]}]
    assert doc["link_loss"]["unreachable"] == []
    # the generated controller flown under every fault (its Python reference at --quick size)
    assert "## The generated controller under the same faults" in md
    for key, d in doc.items():
        e = d["sampled"]
        assert e["backend"] == "python" and e["omega_dot"] == "estimated" and e["ran_to"] == 0.5
        assert e["sampled"]["tracking_error_max"] > 0 and e["continuous"]["status"] == "ok"
        assert e["sampled"]["window"] == d["window"]
        assert f"| {key} | " in md.split("## The generated controller")[1]
    # drone 2 is isolated from 0.125 s: held (not faulted) on each of its 375 samples to the end
    assert doc["unreachable"]["sampled"]["held_samples"] == [0, 375, 0, 0]
    assert not any(any(d["sampled"]["faulted_samples"]) for d in doc.values())


def test_fault_report_flies_the_generated_controller_or_says_why_not(tmp_path):
    """A fault on the 1 ms controller grid is flown (held drone counted); one between two
    controller samples (5.5 ms) is not, and the report says why instead of failing."""
    import json

    from symform.report import faults as report_faults

    on = scenario.loads(doc('[[faults]]\nkind = "link_loss"\nedge = [1, 2]\nstart = 0.005',
                            top='protocols = ["SIDO", "COM"]'))
    off = scenario.loads(doc('[[faults]]\nkind = "link_loss"\nedge = [1, 3]\nstart = 0.0055',
                             top='protocols = ["SIDO", "COM"]'))
    with pytest.warns(UnreachableWarning):
        path = report_faults.build({"on": on, "off": off}, tmp_path, progress=None, backend="vm",
                                   sampled_backend="python")
    md = path.read_text()
    got = json.loads((tmp_path / "metrics.json").read_text())["faults"]
    assert got["on"]["sampled"]["held_samples"] == [0, 15, 0, 0]              # 5 ms .. 20 ms, drone 2
    assert got["on"]["sampled"]["continuous"]["status"] == "ok"
    assert "fault time: expected a whole number of controller periods (0.001 s), received 0.0055 s" in \
        got["off"]["sampled"]["not_flown"]
    assert "- `off`: not flown (" in md and "| on | " in md.split("## The generated controller")[1]
    with pytest.raises(ParameterError, match="sampled_backend: expected one of 'auto', 'c', 'python', None"):
        report_faults.build({"on": on}, tmp_path / "x", progress=None, sampled_backend="fortran")
