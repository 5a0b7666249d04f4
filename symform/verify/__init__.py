"""Verification: the paper's claims checked exactly (SymPy) and numerically (CasADi).

``claims`` (the API: Claim, Space, check), ``setting`` (one follower's symbolic setting),
``paper`` (the paper's claims, encoded from its text), ``lyapunov`` (derivation and
certificate), ``audit`` (everything for a scenario, and verification.json).
"""
from .claims import Claim, Space, Verdict, check, check_all  # noqa: F401
