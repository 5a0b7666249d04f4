"""The verification: the checker on claims with known answers, the paper's claims, the certificate."""
from __future__ import annotations

import json

import casadi as ca
import pytest
import sympy as sp

from conftest import PAPER_TXT
from symform import graph, scenario, simulate
from symform.cli import main
from symform.law import PROTOCOLS
from symform.testing import assert_claim_fails, assert_claim_holds
from symform.verify import audit, lyapunov, paper
from symform.verify.claims import Claim, Space, check
from symform.verify.setting import DroneSetting

N = 1000   # the minimum the checker accepts; enough to hit every sampled regime


# ---------------------------------------------------------------------- the checker itself
def toy_space():
    x, y = ca.SX.sym("x"), ca.SX.sym("y")

    def sampler(rng, n):
        return {"x": rng.normal(size=(n, 1)), "y": rng.normal(size=(n, 1))}
    return x, y, Space((("x", x, ["x"]), ("y", y, ["y"])), sampler)


def test_checker_passes_true_and_catches_false_toy_claims():
    x, y, space = toy_space()
    assert_claim_holds(Claim("square", "", "identity", (x + y) ** 2, x * x + 2 * x * y + y * y, space))
    v = assert_claim_fails(Claim("wrong_sign", "", "identity", (x - y) ** 2, x * x + 2 * x * y + y * y, space))
    assert "x*y" in v.residual.replace(" ", "")       # the exact residual names the wrong term: -4 x y
    assert_claim_fails(Claim("dropped", "", "identity", (x + y) ** 2, x * x + y * y, space))
    # inequality: x^2 + y^2 >= 2 x y is true (a certificate proves it), 3 x y <= x^2 + y^2 is false
    cert = lambda: (sp.expand((sp.Symbol("x") - sp.Symbol("y")) ** 2 - (sp.Symbol("x") ** 2 + sp.Symbol("y") ** 2  # noqa: E731
                                                                           - 2 * sp.Symbol("x") * sp.Symbol("y"))) == 0, "(x-y)^2")
    assert_claim_holds(Claim("amgm", "", "inequality", 2 * x * y, x * x + y * y, space, certificate=cert))
    v = assert_claim_fails(Claim("not_amgm", "", "inequality", 3 * x * y, x * x + y * y, space))
    pt = v.counterexample["point"]
    assert 3 * pt["x"] * pt["y"] > pt["x"] ** 2 + pt["y"] ** 2       # the counterexample is one


def test_an_inequality_without_certificate_is_not_called_proved():
    x, y, space = toy_space()
    v = check(Claim("amgm_no_cert", "", "inequality", 2 * x * y, x * x + y * y, space), n=N)
    assert v.numeric == "holds" and v.exact == "undecided"


def test_cancellation_of_large_terms_is_not_a_failure():
    """1e8 x - 1e8 x + y == y: the residual is round-off relative to the terms' magnitude."""
    x, y, space = toy_space()
    big = 1e8 * ca.sin(x) + y - 1e8 * ca.sin(x)
    assert_claim_holds(Claim("cancel", "", "identity", big + 0.1 * x, y + 0.1 * x, space))


@pytest.mark.parametrize("protocol", ["SIDO", "IDO", "COM"])
def test_checker_catches_a_wrong_sign_and_a_dropped_term_in_the_law(protocol):
    """Variants of the paper's (true) E~_theta derivative: every wrong one is caught by both methods."""
    st = DroneSetting(PROTOCOLS[protocol])
    e, v = st.e, st.v
    lhs = st.present(st.ddt(e["e_theta"]))
    c = e["c"]
    good = c * (e["e_omega"] + e["omega_id"]) - v["s_omega"] - v["b"] * v["dtheta0"] + v["p_theta"] * st.state("xi_theta")
    assert_claim_holds(Claim("good", "", "identity", lhs, st.present(good), st.space), n=N)
    wrong_sign = c * (e["e_omega"] + e["omega_id"]) + v["s_omega"] - v["b"] * v["dtheta0"] + v["p_theta"] * st.state("xi_theta")
    dropped = c * (e["e_omega"] + e["omega_id"]) - v["s_omega"] + v["p_theta"] * st.state("xi_theta")
    for bad in (wrong_sign, dropped):
        assert_claim_fails(Claim("bad", "", "identity", lhs, st.present(bad), st.space), n=N)


def test_helper_messages_carry_the_residual():
    x, y, space = toy_space()
    with pytest.raises(AssertionError, match="residual") as e:
        assert_claim_holds(Claim("oops", "", "identity", x + y, x, space))
    assert "counterexample" in str(e.value)


# ---------------------------------------------------------------------- the paper's claims
def verdicts(cfg):
    return {c.name: check(c, n=N) for c in paper.drone_claims(cfg)}


def test_sido_exact_verdicts():
    v = verdicts(PROTOCOLS["SIDO"])
    for name in ("E_theta_derivative", "E_theta_closed_loop", "mu0_derivative"):
        assert v[name].exact == v[name].numeric == "holds", name
    e = v["E_omega_closed_loop"]
    assert e.exact == e.numeric == "fails"
    assert e.residual.replace(" ", "") == "[0]c*xi_theta_roll;[1]c*xi_theta_pitch;[2]c*xi_theta_yaw"
    assert e.corrected.exact == e.corrected.numeric == "holds"
    xi = v["Xi_perturbation"]
    assert xi.exact == "fails" and "-2*d_dot_roll" in xi.residual and xi.corrected.exact == "holds"
    for name in ("Vdot_young", "Vdot_young_converged", "Vdot_alpha_gamma"):
        assert v[name].exact == v[name].numeric == "fails", name
        assert v[name].counterexample is not None


def test_claims_that_hold_in_one_mode_and_not_another():
    ido_cmd = verdicts(PROTOCOLS["IDO"])
    ido_app = verdicts(PROTOCOLS["IDO"].with_(ido_observer_input="applied"))
    assert ido_cmd["mu0_derivative"].exact == "fails" and "delta_u_roll/inertia_roll" in ido_cmd["mu0_derivative"].residual
    assert ido_app["mu0_derivative"].exact == "holds"
    est = verdicts(PROTOCOLS["SIDO"].with_(omega_dot="estimated"))
    assert est["mu0_derivative"].exact == "fails" and "s_dtilde_roll/c" in est["mu0_derivative"].residual
    assert est["mu0_derivative"].corrected.exact == "holds"


def test_every_verdict_agrees_between_methods():
    for cfg in (PROTOCOLS["SIDO"], PROTOCOLS["COM"].with_(omega_dot="estimated")):
        for name, v in verdicts(cfg).items():
            assert v.agree, (name, v.exact, v.numeric, v.detail)
            assert v.points >= 1000


def test_lemma4_fails_with_the_transformed_error_and_the_correction_is_certified():
    l4 = {c.mode: check(c, n=N) for c in paper.lemma4_claims(graph.paper_default())}
    assert l4["SIDO (xi free)"].exact == "fails" and l4["SIDO (xi free)"].corrected.exact == "holds"
    assert l4["IDO/COM (xi = 0)"].exact == "holds"


@pytest.mark.skipif(not PAPER_TXT.exists(), reason=f"the paper is not at {PAPER_TXT}")
def test_references_quote_the_paper_verbatim():
    text = PAPER_TXT.read_text(encoding="utf-8")
    for name, ref in paper.REFERENCES.items():
        assert ref in text, name
    for ref in (audit.REF_BOUND, audit.REF_CONDITIONS, audit.REF_FINITE):
        assert ref in text
    for part in audit.REF_LEMMA1.split(" ... "):
        assert part in text


# ---------------------------------------------------------------------- the Lyapunov argument
@pytest.fixture(scope="module")
def derivation():
    return lyapunov.derive(PROTOCOLS["SIDO"])


def test_error_dynamics_are_computed_not_typed(derivation):
    """A, B against the hand derivation (paper's law): per axis, z = (E_theta, xi_theta, E_omega, xi_omega)."""
    d = derivation
    assert d.identity_holds and d.free_of_state
    p = d.params
    c = p["deg"] + p["b"]
    for k, a in enumerate(("roll", "pitch", "yaw")):
        Kt, Ko, Pt, Po, J = (p[f"{n}.{a}"] for n in ("k_theta", "k_omega", "p_theta", "p_omega", "inertia"))
        want = sp.Matrix([[-Kt, 0, c, 0], [0, -Pt, 0, c], [-c, 2 * c, -Ko, 0], [0, -c, 0, -Po]])
        idx = [k, 3 + k, 6 + k, 9 + k]
        assert sp.simplify(d.A.extract(idx, idx) - want) == sp.zeros(4, 4)
        wantB = sp.Matrix([[0, 0], [0, 0], [-1, 0], [0, 1 / J]])
        assert sp.simplify(d.B.extract(idx, [k, 3 + k]) - wantB) == sp.zeros(4, 2)
    remaining = [ct for ct in d.cross_terms() if not ct["cancels"] and ct["terms"].count("roll") == 2]
    assert {ct["terms"] for ct in remaining} == {"xi_theta.roll * E_omega.roll", "E_omega.roll * D~.roll",
                                                 "xi_omega.roll * dU.roll"}


def test_gain_conditions_are_the_ldl_pivots(derivation):
    cond = lyapunov.conditions(derivation)["roll"]
    p = derivation.params
    c = sp.Symbol("c", positive=True)
    Pt, Ko = p["p_theta.roll"], p["k_omega.roll"]
    # the third pivot is (P_theta (K_omega - 1/2) - c^2) / P_theta
    assert sp.simplify(cond[2] - (Pt * (Ko - sp.Rational(1, 2)) - c ** 2) / Pt) == 0
    assert sp.simplify(cond[3] - (p["p_omega.roll"] - sp.Rational(1, 2))) == 0


def test_certificate_expands_back_to_zero(derivation):
    """Re-check the proof object here, independently of Certificate.verify."""
    cert = lyapunov.certify(scenario.paper(), "SIDO", derivation)
    assert cert.conditions_ok and 0 < float(cert.alpha) <= cert.alpha_max
    assert cert.alpha_max == pytest.approx(1.0, rel=1e-9)      # 2 lambda_min, set by P_omega - 1/2 = 0.5
    for d in cert.drones:
        assert all(x >= 0 for x in d["D"])
        assert sp.expand(d["identity"]) == 0
        # and the identity really contains V': dropping it breaks the expansion
        assert sp.expand(d["identity"] - derivation.vdot.xreplace(d["subs"])) != 0


def test_no_certificate_for_gains_that_break_the_derived_condition(derivation):
    from symform.law import Gains

    sc = scenario.paper()
    bad = Gains(k_theta=1, k_omega=1, p_theta=0.1, p_omega=1)     # paper's conditions hold, ours do not
    sc = sc.with_(gains=(bad,) * sc.n)
    cert = lyapunov.certify(sc, "SIDO", derivation)
    assert not cert.conditions_ok and cert.alpha_max <= 0


# ---------------------------------------------------------------------- the audit, JSON and CLI
@pytest.fixture(scope="module")
def short_audit():
    sc = scenario.paper()
    f = sc.formation("SIDO", omega_dot="exact")
    r = simulate.simulate(f, f.initial_state(sc.theta0, sc.omega0), dt=1e-4, horizon=0.5, sample_every=10)
    return audit.run(sc, n=N, trajectory=r, protocols=("SIDO", "COM"), modes=("exact", "estimated"))


def test_verification_json_shape(short_audit, tmp_path):
    path = short_audit.write(tmp_path / "verification.json")
    rows = json.loads(path.read_text())
    assert isinstance(rows, list) and len(rows) > 20
    for r in rows:
        for key in ("name", "reference", "kind", "mode", "exact", "numeric", "residual", "counterexample"):
            assert key in r
        assert r["kind"] in ("identity", "inequality")
        assert r["exact"] in ("holds", "fails", "undecided") and r["numeric"] in ("holds", "fails", "undecided")
        if r["exact"] == "holds" and r["kind"] == "identity":
            assert r["residual"] == ""
    names = {r["name"] for r in rows}
    assert {"lyapunov_certificate", "certificate_along_trajectory", "lemma1_gain_conditions", "tracking_bound"} <= names


def test_certified_inequality_holds_along_the_simulation(short_audit):
    row = next(v for v in short_audit.verdicts if v.name == "certificate_along_trajectory")
    assert row.numeric == "holds", row.detail
    l1 = next(v for v in short_audit.verdicts if v.name == "lemma1_gain_conditions")
    assert l1.exact == "fails"          # h1 = 0.01, h2 = 0.001 are far below 1.5 sqrt(P), 1.1 P


def test_verify_cli_exits_0_with_a_summary_when_claims_fail_and_1_with_strict(tmp_path, capsys):
    """Finding that the paper's claims fail is the check working (exit 0); --strict is for CI (exit 1)."""
    toml = scenario.paper().with_sim(horizon=0.02).to_toml()
    cfg = tmp_path / "s.toml"
    cfg.write_text(toml)
    out = tmp_path / "v.json"
    argv = ["verify", "--scenario", str(cfg), "--points", "1000", "--out", str(out), "--no-trajectory"]
    assert main(argv) == 0 and out.exists()
    text = capsys.readouterr().out
    assert "E_omega_closed_loop" in text and "verify ran: " in text and "required claim(s) of the paper fail" in text
    assert main(argv + ["--strict"]) == 1
    assert main(argv + ["--strict", "--require", "E_theta_derivative"]) == 0
    assert "every required claim holds" in capsys.readouterr().out
    assert main(["verify", "--scenario", str(cfg), "--points", "10"]) == 2
