"""Tests of symform.linear: the linear error system against the derivation and against simulation."""
from __future__ import annotations

import control
import numpy as np
import pytest
import sympy as sp

from symform import linear, scenario as scn, stability
from symform.errors import ParameterError
from symform.law import PROTOCOLS
from symform.layout import AXES
from symform.simulate import simulate


def _run(sc, protocol="SIDO", sample_every=1, backend="vm"):
    f = sc.formation(protocol, omega_dot="exact", with_faults=False)
    return simulate(f, f.initial_state(sc.theta0, sc.omega0), dt=sc.sim.dt, horizon=sc.sim.horizon,
                    sample_every=sample_every, backend=backend)


def test_axis_matrices_A_is_the_stability_matrix():
    A, B, C = linear.axis_matrices(7.0, 11.0, 3.0, 2.0, 1.5, 4.0)
    np.testing.assert_array_equal(A, stability.error_matrix(7.0, 11.0, 3.0, 2.0, 1.5))   # the same function: exact
    assert B.shape == (4, 2) and C.tolist() == [[1.0, 1.0, 0.0, 0.0]]


@pytest.mark.slow
@pytest.mark.parametrize("proto", ["SIDO", "IDO"])
def test_B_is_the_derived_one(proto, rng):
    """``B`` equals ``lyapunov.derive(...).B`` axis by axis at random inertias (exact: dyadic rationals)."""
    from symform.verify import lyapunov

    der = lyapunov.derive(PROTOCOLS[proto])
    antisat = PROTOCOLS[proto].antisat
    vals = {lab: sp.Rational(int(rng.integers(1, 2 ** 12)), 64) for lab in der.params}
    Bd = np.array(der.B.xreplace({der.params[k]: v for k, v in vals.items()}), dtype=float)
    nf = len(der.z) // 3
    for k, ax in enumerate(AXES):
        g = 1.0 / float(vals[f"inertia.{ax}"])
        _, B, _ = linear.axis_matrices(1, 1, 1, 1, 1, g, antisat)
        idx = [j * 3 + k for j in range(nf)]
        np.testing.assert_array_equal(Bd[np.ix_(idx, [k, 3 + k])], B)


def test_named_signals_and_shapes():
    sc = scn.paper()
    net = linear.network_system(sc)
    assert isinstance(net, control.StateSpace)
    assert net.ninputs == 24 and net.noutputs == 12 and net.nstates == 48
    assert net.input_labels[0] == "dtilde_1_roll" and net.input_labels[12] == "delta_u_1_roll"
    assert net.output_labels[-1] == "track_err_4_yaw"
    d = linear.drone_system(sc, 2)
    assert d.output_labels == ["y_2_roll", "y_2_pitch", "y_2_yaw"]
    with pytest.raises(ParameterError, match="drone"):
        linear.drone_system(sc, 5)


def test_output_map_is_the_tracking_error_exactly():
    """``C z = Theta - Theta_0`` along a run: an algebraic identity (round-off only, 1e-12 of the scale)."""
    sc = scn.paper().with_sim(horizon=0.01, dt=1e-4, sample_every=1)
    r = _run(sc)
    s = linear.signals_from_result(r)
    net = linear.network_system(sc)
    err = s.track_err.reshape(len(s.time), -1)
    np.testing.assert_allclose(s.z @ net.C.T, err, rtol=0, atol=1e-12 * max(1.0, np.abs(s.z).max()))


def test_forced_response_reproduces_the_simulation():
    """python-control's forced response of the network, driven by the measured D~ and Delta U from
    the measured z(0), reproduces the simulated tracking error. Tolerance 2e-3 of its peak: the
    inputs are interpolated linearly between the stored steps while RK4 evaluates them mid-step."""
    sc = scn.paper().with_sim(horizon=0.05, dt=1e-4, sample_every=1)
    r = _run(sc)
    s = linear.signals_from_result(r)
    net = linear.network_system(sc)
    w = np.hstack([s.dtilde.reshape(len(s.time), -1), s.delta_u.reshape(len(s.time), -1)]).T
    resp = control.forced_response(net, s.time, w, X0=s.z[0])
    err = s.track_err.reshape(len(s.time), -1)
    assert np.abs(resp.outputs.T - err).max() <= 2e-3 * np.abs(err).max()


def test_faults_are_refused():
    from symform.faults import LinkLoss

    sc = scn.paper()
    with_f = sc.with_(faults=(LinkLoss(edge=(1, 2), start=0.001),))
    with pytest.raises(ParameterError, match="faults"):
        linear.network_system(with_f)
