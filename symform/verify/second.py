"""What the paper report needs from the audit's second pass, computed once from its runs.

:func:`for_report` gives the transient metrics of the runs, a long SIDO run (the observer error
and the ultimate bound over a horizon the paper does not give) and the a priori premises; the
full second pass (premises measured along the loop, sensitivity, symmetry, provenance) is
``analysis/audit_second_pass.py`` (``reports/audit/``).
"""
from __future__ import annotations

from dataclasses import dataclass

from .. import metrics as metrics_mod

__all__ = ["ReportExtras", "for_report"]


@dataclass
class ReportExtras:
    transients: dict          # protocol -> Transient
    longrun: object           # horizon.LongRun or None
    premises: list            # a priori premises (and Assumption 3 from the runs)


def for_report(scenario, runs: dict, *, long_horizon: float | None = None, alpha: float | None = None,
               backend: str | None = None, progress=None, xi_points: int = 10) -> ReportExtras:
    """Transients of ``runs`` (protocol -> :class:`~symform.study.Run`), a long SIDO run, the premises.

    ``long_horizon``: s (default 5x the scenario's horizon, at most 100 s; 0 skips it).
    ``alpha``: the certified alpha of the corrected bound (default: certified here).
    """
    from . import horizon, premises

    trans = {}
    for p, r in runs.items():
        lo, hi = scenario.formation(p, with_faults=False).bounds()
        trans[p] = metrics_mod.transient(r.result, bounds=(lo, hi))
    h = min(5 * scenario.sim.horizon, 100.0) if long_horizon is None else float(long_horizon)
    lr = None
    if h > 0 and "SIDO" in [c.name for c in scenario.protocols] and not scenario.faults:
        lr = horizon.long_run(scenario, h, width=min(10.0, h / 10), protocols=("SIDO",), alpha=alpha,
                              backend=backend, progress=progress)
    prem = premises.premises(scenario, {p: r.result for p, r in runs.items()}, xi_points=xi_points, measured=False)
    return ReportExtras(trans, lr, prem)
