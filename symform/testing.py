"""Helpers for users' own derivation tests (pytest-friendly).

    from symform.testing import assert_claim_holds
    assert_claim_holds(my_claim)          # fails with the residual and a counterexample
"""
from __future__ import annotations

from .verify.claims import Claim, Verdict, check

__all__ = ["assert_claim_holds", "assert_claim_fails"]


def _describe(v: Verdict) -> str:
    lines = [f"claim {v.name!r} ({v.mode or 'no mode'}): exact {v.exact}, numeric {v.numeric}"]
    if v.residual:
        lines.append(f"  residual: {v.residual}")
    if v.detail:
        lines.append(f"  {v.detail}")
    if v.counterexample:
        pt = v.counterexample.get("point", {})
        shown = ", ".join(f"{k}={val:.6g}" for k, val in list(pt.items())[:12])
        lines.append(f"  counterexample: {shown}{' ...' if len(pt) > 12 else ''}")
    return "\n".join(lines)


def assert_claim_holds(claim: Claim, *, n: int = 2000, seed: int = 0, exact: bool = True) -> Verdict:
    """Assert that ``claim`` holds by both methods (``undecided`` counts as not holding).

    Returns the verdict; raises ``AssertionError`` with the residual and a counterexample.
    """
    v = check(claim, n=n, seed=seed, exact=exact)
    want = ("holds",) if exact else ("holds",)
    if v.numeric not in want or (exact and v.exact not in want):
        raise AssertionError(_describe(v))
    return v


def assert_claim_fails(claim: Claim, *, n: int = 2000, seed: int = 0, exact: bool = True) -> Verdict:
    """Assert that ``claim`` is refuted by both methods (for tests of wrong statements)."""
    v = check(claim, n=n, seed=seed, exact=exact)
    if v.numeric != "fails" or (exact and v.exact != "fails"):
        raise AssertionError("expected the claim to fail by both methods:\n" + _describe(v))
    return v
