"""Your own law: a law defined here, in the test file, through every stage of symform unchanged.

The law ("half-K") is the paper's COM law with half the attitude gain in its virtual control and
the coupling term c E~_theta alone in its control law (no observer, no auxiliary system):

    Omega_id = (-K_theta/2 E~_theta + s_omega + b Theta_0') / c,
    U = -G^{-1} [K_omega E~_omega + F - Omega_id' + c E~_theta].

By hand, along the closed loop (D~ = D^ - D = -D without observer, sat(U) = U + Delta U):
E~_theta' = -K_theta/2 E~_theta + c E~_omega and E~_omega' = -K_omega E~_omega - D~ - c E~_theta + G dU,
so V = 1/2 (|E~_theta|^2 + |E~_omega|^2) has V' = -K_theta/2 |E~_theta|^2 - K_omega |E~_omega|^2
- E~_omega.D~ + E~_omega.G dU; with the paper's Young weights M(0) = diag(K_theta/2, K_omega - 1)
per axis, so alpha_max = 2 min(K_theta/2, K_omega - 1) = 500 at the paper's gains (500, 500).
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from codegen_support import build, needs_cc, outputs_vector, random_case
from symform import law, lawdef, metrics, scenario, simulate
from symform.codegen import discrete, sil
from symform.errors import ParameterError
from symform.verify import lyapunov
from symform.verify.claims import Claim, check
from symform.verify.setting import DroneSetting


def half_k_virtual_control(s):
    return (-0.5 * s.k_theta * s.e_theta + s.s_omega + s.b * s.dtheta0) / s.c


def half_k_control_law(s):
    return -(s.k_omega * s.e_omega + s.f + s.d_hat - s.omega_id_dot + s.c * s.e_theta) / s.g


def half_k_lyapunov(s):
    return 0.5 * (ca.sumsqr(s.e_theta) + ca.sumsqr(s.e_omega))


HALF_K = law.COM_LAW.with_(name="half-K", virtual_control=half_k_virtual_control,
                           control_law=half_k_control_law, lyapunov=half_k_lyapunov)
CFG = law.LawConfig("half-K", definition=HALF_K)


@pytest.fixture(scope="module")
def sc():
    """The paper's scenario with the user's protocol beside COM, 20 steps of 1 ms."""
    base = scenario.paper()
    return base.with_(protocols=(base.protocol("COM"), CFG)).with_sim(dt=1e-3, horizon=0.02, sample_every=10)


@pytest.fixture(scope="module")
def der():
    return lyapunov.derive(CFG.with_(omega_dot="exact"))


# ---------------------------------------------------------------------- verify, derive, certify
def test_user_claim_checked_both_ways():
    """A claim of the user's own (E~_theta' = -K_theta/2 E~_theta + c E~_omega), and a false one."""
    st = DroneSetting(CFG.with_(omega_dot="exact"))
    lhs = st.ddt(st.e["e_theta"])
    rhs = -0.5 * st.v["k_theta"] * st.e["e_theta"] + st.e["c"] * st.e["e_omega"]
    v = check(Claim("E_theta_half_k", "ours", "identity", lhs, rhs, st.space), n=1000)
    assert v.exact == "holds" and v.numeric == "holds"
    wrong = check(Claim("E_theta_full_k", "ours", "identity", lhs, rhs - 0.5 * st.v["k_theta"] * st.e["e_theta"],
                        st.space), n=1000)
    assert wrong.exact == "fails" and wrong.numeric == "fails"


def test_derivation_of_the_user_law(der):
    assert der.certifiable and der.identity_holds and der.free_of_state
    assert der.z_labels[:3] == ["E_theta.roll", "E_theta.pitch", "E_theta.yaw"] and len(der.z) == 6
    p = der.params
    c = p["deg"] + p["b"]
    for k, a in enumerate(("roll", "pitch", "yaw")):
        J = p[f"inertia.{a}"]
        want = sp.Matrix([[-p[f"k_theta.{a}"] / 2, c], [-c, -p[f"k_omega.{a}"]]])
        assert sp.simplify(der.A.extract([k, 3 + k], [k, 3 + k]) - want) == sp.zeros(2, 2)
        wantB = sp.Matrix([[0, 0], [-1, 1 / J]])
        assert sp.simplify(der.B.extract([k, 3 + k], [k, 3 + k]) - wantB) == sp.zeros(2, 2)
    remaining = [ct["terms"] for ct in der.cross_terms() if not ct["cancels"] and ct["terms"].count("roll") == 2]
    assert set(remaining) == {"E_omega.roll * D~.roll", "E_omega.roll * dU.roll"}


def test_certificate_of_the_user_law_expands_to_zero(sc, der):
    cert = lyapunov.certify(sc, "half-K", der)
    assert cert.conditions_ok and cert.verify()[0]
    assert cert.alpha_max == pytest.approx(500.0, rel=1e-9)     # 2 min(K_theta/2, K_omega - 1), module docstring
    for d in cert.drones:
        assert all(x >= 0 for x in d["D"]) and sp.expand(d["identity"]) == 0


def test_cannot_certify_says_why(sc):   # 4.3 s alone, 1.8 s in this file (loaded 2-core machine); was ~7 min
    """A candidate that is not quadratic, and error dynamics that are not affine: named, not certified."""
    quartic = CFG.with_(definition=HALF_K.with_(lyapunov=lambda s: ca.sumsqr(s.e_theta) ** 2 + ca.sumsqr(s.e_omega)))
    cert = lyapunov.certify(sc, quartic)
    assert not cert.conditions_ok and "not a quadratic form" in cert.why and cert.why.startswith("cannot certify")
    assert not cert.verify()[0]
    curved = CFG.with_(definition=HALF_K.with_(
        virtual_control=lambda s: (-s.k_theta * ca.sin(s.e_theta) + s.s_omega + s.b * s.dtheta0) / s.c))
    cert = lyapunov.certify(sc, curved)
    assert not cert.conditions_ok and "not affine" in cert.why


def test_a_quartic_candidate_is_named_not_quadratic():
    """The quartic half of test_cannot_certify_says_why at the level of derive (which settles "not a quadratic
    form" from the Hessian of V at random states); the dynamics stay the affine half-K ones."""
    quartic = CFG.with_(definition=HALF_K.with_(lyapunov=lambda s: ca.sumsqr(s.e_theta) ** 2 + ca.sumsqr(s.e_omega)))
    d = lyapunov.derive(quartic.with_(omega_dot="exact"))
    assert not d.certifiable and d.P is None and "not a quadratic form" in d.why and "affine" not in d.why
    assert d.identity_holds and d.free_of_state


# ---------------------------------------------------------------------- simulate (VM and compiled)
def test_simulate_the_user_law(sc):
    f = sc.formation("half-K")
    assert f.law.state.names == ("theta", "omega")
    r = simulate.simulate(f, f.initial_state(sc.theta0, sc.omega0), dt=sc.sim.dt, horizon=sc.sim.horizon,
                          sample_every=sc.sim.sample_every, backend="vm")
    m = metrics.compute(r, sc.sim.window_start)
    assert r.meta["law"]["name"] == "half-K" and np.all(np.isfinite(r.x))
    assert np.all(np.isfinite(r.signal("u_cmd"))) and len(m.drones) == 4
    com = sc.formation("COM")
    rc = simulate.simulate(com, com.initial_state(sc.theta0, sc.omega0), dt=sc.sim.dt, horizon=sc.sim.horizon,
                           sample_every=sc.sim.sample_every, backend="vm")
    assert not np.allclose(rc.signal("u_cmd")[1:], r.signal("u_cmd")[1:])       # the torque is the user's law


@needs_cc
def test_compiled_path_runs_the_user_law(sc, tmp_path, monkeypatch):
    monkeypatch.setenv("SYMFORM_CACHE", str(tmp_path))
    f = sc.formation("half-K")
    x0 = f.initial_state(sc.theta0, sc.omega0)
    kw = dict(dt=sc.sim.dt, horizon=sc.sim.horizon, sample_every=sc.sim.sample_every)
    vm = simulate.simulate(f, x0, backend="vm", **kw)
    nat = simulate.simulate(f, x0, backend="native", **kw)
    # the same CasADi function, compiled: round-off only (tests/test_native.py: 1e-12 relative)
    assert np.allclose(nat.x, vm.x, rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------------- code generation and SIL
@pytest.fixture(scope="module")
def built(tmp_path_factory, sc):
    spec = discrete.spec_from_scenario(sc, "half-K", 2)
    return build(tmp_path_factory, spec)


@needs_cc
def test_generated_c_of_the_user_law_equals_casadi(built, rng):
    assert built.ctrl.nx == 0                           # no observer, no auxiliary system: no internal state
    got, want = [], []
    for k in range(300):
        st, inp = random_case(rng, built.ctrl, [1.0, 1e-3][k % 2])
        po, co = built.ctrl.step(st, inp), built.c.step(st, inp)
        assert po.fault == co.fault == 0
        got.append(outputs_vector(co))
        want.append(outputs_vector(po))
    got, want = np.array(got), np.array(want)
    # double C against CasADi's evaluation of the same expression graph: round-off (a few ulps of the torque)
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


@needs_cc
def test_software_in_the_loop_flies_the_user_law(sc, tmp_path):
    py = sil.run(sc, "half-K", horizon=0.02, backend="python", sample_every=5)
    c = sil.run(sc, "half-K", horizon=0.02, backend="c", sample_every=5, build_dir=tmp_path)
    assert py.faults.max() == c.faults.max() == 0
    # same arithmetic in C double and CasADi (tests/test_codegen_sil.py: 1e-12 relative)
    assert np.all(np.abs(c.torque - py.torque) <= 1e-12 * np.max(np.abs(py.torque)))


# ---------------------------------------------------------------------- TOML, and bad definitions
TOML = """
name = "mine"
protocols = ["COM", "half"]
[custom_protocols.half]
base = "COM"
virtual_control = "(-0.5*k_theta*e_theta + s_omega + b*dtheta0)/c"
control_law = "-(k_omega*e_omega + f + d_hat - omega_id_dot + c*e_theta)/g"
lyapunov = "0.5*(e_theta^2 + e_omega^2)"
[simulation]
dt = 0.001
horizon = 0.02
sample_every = 10
"""


def test_a_law_in_toml_is_the_same_law(sc):
    t = scenario.loads(TOML)
    assert scenario.loads(t.to_toml()) == t                 # written back and read again: the same scenario
    f, g = t.formation("half"), sc.formation("half-K")
    x0 = f.initial_state(np.full((4, 3), 0.01), np.zeros((4, 3)))
    a = np.array(f.rhs(x0, 0.1)[0]).ravel()
    b = np.array(g.rhs(x0, 0.1)[0]).ravel()
    # the same law written as text and as Python: the same right-hand side to round-off
    assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))


def test_bad_definitions_name_the_part_and_the_signal():
    with pytest.raises(lawdef.LawDefinitionError, match=r"control_law.*'d'.*available"):
        law.DroneLaw(CFG.with_(definition=HALF_K.with_(control_law=lambda s: s.d)))
    with pytest.raises(ParameterError, match="virtual_control"):
        HALF_K.with_(virtual_control="k_theta * nonsense")
    with pytest.raises(lawdef.LawDefinitionError, match="expected parts among"):
        HALF_K.with_(virtual=lambda s: s.theta)
    with pytest.raises(lawdef.LawDefinitionError, match="d_hat"):
        lawdef.Observer((("q", "0*theta"),))
    with pytest.raises(ValueError, match=r"custom_protocols\.bad\.control_law.*u_sat"):
        scenario.loads('protocols = ["bad"]\n[custom_protocols.bad]\ncontrol_law = "u_sat"\n')


def test_paper_protocols_are_definitions():
    """One path: SIDO, IDO, COM are LawDefinitions assembled by the same DroneLaw, SIDO+ too."""
    for name, d in (("SIDO", law.SIDO_LAW), ("IDO", law.IDO_LAW), ("COM", law.COM_LAW)):
        assert law.PROTOCOLS[name].definition is d and law.DroneLaw(law.PROTOCOLS[name]).definition is d
    plus = law.LAWS["SIDO+"]
    assert plus.observer and plus.antisat and plus.law.control_law is law.corrected_control_law
