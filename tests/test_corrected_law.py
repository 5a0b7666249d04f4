"""The corrected law SIDO+ (c (E~_theta + xi_theta) in the law): its derivation and certificate,
re-checked here like the paper law's in tests/test_verify.py, and the worked example's quick run."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import sympy as sp

from symform import law, scenario
from symform.verify import lyapunov

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def plus():
    return lyapunov.derive(law.LAWS["SIDO+"].with_(omega_dot="exact"))


def test_the_cross_term_cancels(plus):
    """Per axis, A = [[-K_theta, 0, c, 0], [0, -P_theta, 0, c], [-c, 0, -K_omega, 0], [0, -c, 0, -P_omega]]:
    the paper's law has A[E_omega, xi_theta] = 2c, SIDO+ has 0, and every remaining coupling is skew."""
    assert plus.certifiable
    p = plus.params
    c = p["deg"] + p["b"]
    for k, a in enumerate(("roll", "pitch", "yaw")):
        idx = [k, 3 + k, 6 + k, 9 + k]
        want = sp.Matrix([[-p[f"k_theta.{a}"], 0, c, 0], [0, -p[f"p_theta.{a}"], 0, c],
                          [-c, 0, -p[f"k_omega.{a}"], 0], [0, -c, 0, -p[f"p_omega.{a}"]]])
        assert sp.simplify(plus.A.extract(idx, idx) - want) == sp.zeros(4, 4)
    remaining = {ct["terms"] for ct in plus.cross_terms() if not ct["cancels"] and ct["terms"].count("roll") == 2}
    assert remaining == {"E_omega.roll * D~.roll", "xi_omega.roll * dU.roll"}     # no xi_theta * E_omega
    # V' is exactly the sum of the squares with their gains plus the two input terms
    z = dict(zip(plus.z_labels, plus.z))
    w = dict(zip(plus.w_labels, plus.w))
    want_v = 0
    for a in ("roll", "pitch", "yaw"):
        want_v += (-p[f"k_theta.{a}"] * z[f"E_theta.{a}"] ** 2 - p[f"p_theta.{a}"] * z[f"xi_theta.{a}"] ** 2
                   - p[f"k_omega.{a}"] * z[f"E_omega.{a}"] ** 2 - p[f"p_omega.{a}"] * z[f"xi_omega.{a}"] ** 2
                   - z[f"E_omega.{a}"] * w[f"D~.{a}"] + z[f"xi_omega.{a}"] * w[f"dU.{a}"] / p[f"inertia.{a}"])
    assert sp.simplify(plus.vdot - want_v) == 0


def test_conditions_are_the_papers(plus):
    """SIDO+'s LDL pivots: K_theta, P_theta, K_omega - 1/2, P_omega - 1/2 (no c: any graph)."""
    cond = lyapunov.conditions(plus)["roll"]
    p = plus.params
    want = [p["k_theta.roll"], p["p_theta.roll"], p["k_omega.roll"] - sp.Rational(1, 2),
            p["p_omega.roll"] - sp.Rational(1, 2)]
    assert all(sp.simplify(a - b) == 0 for a, b in zip(cond, want))


def test_certificate_of_the_corrected_law_expands_back_to_zero(plus):
    sc = scenario.paper()
    cert = lyapunov.certify(sc, "SIDO+", plus)
    assert cert.conditions_ok and 0 < float(cert.alpha) <= cert.alpha_max
    # 2 min(K_theta, P_theta, K_omega - 1/2, P_omega - 1/2) = 2 min(500, 3, 499.5, 0.5) (paper's gains)
    assert cert.alpha_max == pytest.approx(1.0, rel=1e-9)
    for d in cert.drones:
        assert all(x >= 0 for x in d["D"])
        assert sp.expand(d["identity"]) == 0
        assert sp.expand(d["identity"] - plus.vdot.xreplace(d["subs"])) != 0


def test_certificate_holds_where_the_papers_law_has_none(plus):
    """Gains that meet the paper's conditions but not the paper law's pivot P_theta (K_omega - 1/2) > c^2:
    the paper's law gets no certificate (tests/test_verify.py), SIDO+ does."""
    sc = scenario.paper()
    bad = law.Gains(k_theta=1, k_omega=1, p_theta=0.1, p_omega=1)
    cert = lyapunov.certify(sc.with_(gains=(bad,) * sc.n), "SIDO+", plus)
    assert cert.conditions_ok and cert.verify()[0]
    assert cert.alpha_max == pytest.approx(0.2, rel=1e-9)         # 2 min(1, 0.1, 0.5, 0.5)


@pytest.mark.slow
def test_worked_example_quick(tmp_path):
    sys.path.insert(0, str(ROOT / "analysis"))
    import corrected_law

    assert corrected_law.main(["--quick", "--out", str(tmp_path), "--points", "1000"]) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    claims = {c["name"]: c for c in res["claims"]}
    assert claims["Vdot_without_cross_term_SIDOplus"]["exact"] == "holds"
    assert claims["Vdot_with_2c_cross_term_SIDO"]["exact"] == "holds"
    assert claims["Vdot_without_cross_term_SIDO"]["exact"] == "fails"
    assert set(res["paper_runs"]) == {"SIDO", "SIDO+", "IDO", "COM"} and len(res["fault_runs"]) == 6
    assert claims["E_omega_closed_loop_SIDOplus"]["exact"] == "holds"
    assert claims["E_omega_closed_loop_SIDO"]["exact"] == "fails"
    assert "SIDO+" in (tmp_path / "report.md").read_text()
