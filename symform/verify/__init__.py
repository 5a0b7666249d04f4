"""Verification: the paper's claims checked exactly (SymPy) and numerically (CasADi).

``claims`` (the API: Claim, Space, check), ``setting`` (one follower's symbolic setting),
``paper`` (the paper's claims, encoded from its text), ``lyapunov`` (derivation and
certificate), ``audit`` (everything for a scenario, and verification.json), ``cli`` (``symform verify``).

The second pass: ``premises`` (the premises of Lemmas 1-4 and Assumptions 1-4 along the closed
loop), ``provenance`` (the paper's numbers traced through the expression graph), ``symmetry``
(symmetries of a scenario and the entries they force equal), ``sensitivity`` (the tables under
every reading of the open choices), ``horizon`` (long runs and the ultimate bound), ``second``
(what the paper report takes from them).

The package re-exports ``Claim``, ``Space``, ``Verdict``, ``check`` and ``check_all`` from
``claims`` on first access (PEP 562): importing a submodule such as ``second`` or ``horizon``,
as the report does when it renders from the results cache, does not import ``claims`` with it.
"""
from __future__ import annotations

import importlib

__all__ = ["Claim", "Space", "Verdict", "check", "check_all"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module(".claims", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
