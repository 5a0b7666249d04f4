"""Sensitivity of the paper's tables to the choices the paper leaves open.

Every option of :mod:`symform.observer` (differentiator ``form``, ``gain_index``, ``output``)
and of :mod:`symform.law` (``ido_observer_input``, ``omega_dot``, ``observer_init``) the
paper does not fix, and the graph (the paper does not print it) among a few reasonable ones, is
varied **one at a time** from the scenario's own reading; every alternative is generated from
the options' registries (:data:`symform.observer.FORMS`, ... :data:`symform.law.OMEGA_DOT_MODES`),
never typed. Each reading reruns the tables with :func:`symform.study.run_protocols`; a protocol
whose law the option does not change (COM has no differentiator, only IDO reads
``ido_observer_input``) reuses the baseline's run.

The result gives, for each headline number, its range over every reading, and for each of the
paper's conclusions whether it survives every reading.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from .. import graph as graph_mod
from .. import metrics as metrics_mod
from .. import paperdata
from ..law import IDO_INPUTS, OBSERVER_INITS, OMEGA_DOT_MODES
from ..observer import FORMS, GAIN_INDEX, OUTPUTS

__all__ = ["Reading", "Sensitivity", "readings", "run", "HEADLINES", "CONCLUSIONS", "GRAPHS"]

#: Graphs tried besides the scenario's (N followers; factories of :mod:`symform.graph`).
GRAPHS = {"chain": graph_mod.chain, "star": graph_mod.star, "ring": graph_mod.ring}


@dataclass(frozen=True)
class Reading:
    """One reading of the open choices: which option, which value (``baseline``: the scenario's)."""

    option: str
    value: str
    scenario: object = field(repr=False, compare=False)


def readings(scenario, graphs=tuple(GRAPHS)) -> list[Reading]:
    """The scenario's reading and every one-at-a-time alternative (generated from the registries)."""
    out = [Reading("baseline", "scenario", scenario)]
    diff = scenario.differentiator
    for opt, allowed in (("form", FORMS), ("gain_index", GAIN_INDEX), ("output", OUTPUTS)):
        for v in allowed:
            if v != getattr(diff, opt):
                out.append(Reading(f"differentiator.{opt}", v, scenario.with_(differentiator=replace(diff, **{opt: v}))))
    law = scenario.law
    for opt, allowed in (("ido_observer_input", IDO_INPUTS), ("omega_dot", tuple(OMEGA_DOT_MODES)),
                         ("observer_init", OBSERVER_INITS)):
        for v in allowed:
            if v != getattr(law, opt):
                out.append(Reading(f"law.{opt}", v, scenario.with_law(**{opt: v})))
    for name in graphs:
        top = GRAPHS[name](scenario.n)
        if top != scenario.topology:
            out.append(Reading("graph", top.name, scenario.with_(topology=top)))
    return out


def _effective(scenario, proto: str):
    """What a protocol's simulation depends on among the open choices (equal -> the same run)."""
    cfg = scenario.protocol(proto)
    ido = cfg.observer and not cfg.antisat
    key = (cfg.observer, cfg.antisat, cfg.omega_dot, cfg.ido_observer_input if ido else "-",
           cfg.observer_init if cfg.observer else "-", scenario.differentiator if cfg.observer else "-",
           scenario.topology)
    return key


#: Headline numbers: name -> (words, unit, function of (metrics, transient) over the table drones).
def _table_drones(m):
    return [d for d in m.drones if d.drone in paperdata.TABLE_DRONES] or list(m.drones)


HEADLINES = {
    "tracking_max": ("worst steady-state tracking error (max over the window, drones 2, 4)", "rad",
                     lambda m, tr: max(max(d.tracking_error_max) for d in _table_drones(m))),
    "consistency_max": ("worst consistency error (max over the window, drones 2, 4)", "rad",
                        lambda m, tr: max(d.consistency_error_max for d in _table_drones(m))),
    "violation_pct": ("saturation violations (% of steps, worst of drones 2, 4)", "%",
                      lambda m, tr: max(d.saturation_violation_pct for d in _table_drones(m))),
    "dtilde_window": ("largest |D~| in the window (drones 2, 4)", "rad/s^2",
                      lambda m, tr: max(max(d.dtilde_max_window) for d in _table_drones(m))),
    "peak_error": ("peak tracking error over the whole run (all drones)", "rad",
                   lambda m, tr: max(max(d.peak_error) for d in tr.drones)),
    "peak_torque_ratio": ("peak commanded |U| / bound (all drones)", "",
                          lambda m, tr: max(max(d.peak_torque_ratio) for d in tr.drones)),
}


def _conv_ok(m, limit):
    return all(d.dtilde_convergence_time is not None and d.dtilde_convergence_time <= limit for d in _table_drones(m))


#: The paper's conclusions as predicates of one reading's per-protocol values.
CONCLUSIONS = {
    "SIDO and IDO track at least 10x better than COM (paper: 1e-5 vs 1e-2 rad)":
        lambda v: all(p in v for p in ("SIDO", "IDO", "COM"))
        and v["COM"]["tracking_max"] >= 10 * max(v["SIDO"]["tracking_max"], v["IDO"]["tracking_max"]),
    "SIDO tracks better than IDO (Table 1)":
        lambda v: "SIDO" in v and "IDO" in v and v["SIDO"]["tracking_max"] < v["IDO"]["tracking_max"],
    "SIDO has no saturation violations (Table 3)":
        lambda v: "SIDO" in v and v["SIDO"]["violation_pct"] == 0,
    "IDO and COM violate more often than SIDO (Table 3)":
        lambda v: all(p in v for p in ("SIDO", "IDO", "COM"))
        and min(v["IDO"]["violation_pct"], v["COM"]["violation_pct"]) > v["SIDO"]["violation_pct"],
    "D~ reaches 0.01 rad/s^2 within 0.5 s and stays (SIDO, IDO)":
        lambda v: all(v[p]["_conv"] for p in ("SIDO", "IDO") if p in v),
}


@dataclass
class Sensitivity:
    """Every reading's headline numbers (the *result*)."""

    readings: list                      # (option, value)
    values: list                        # per reading: protocol -> headline -> float
    conclusions: dict                   # conclusion -> list of bool per reading
    horizon: float
    settle_threshold: float
    reused: list = field(default_factory=list)     # (reading index, protocol) reused from the baseline

    def range(self, protocol: str, headline: str) -> tuple[float, float, str, str]:
        """(min, max, reading of the min, reading of the max) of a headline number."""
        vals = [(v[protocol][headline], f"{o}={val}") for (o, val), v in zip(self.readings, self.values)
                if protocol in v]
        lo = min(vals, key=lambda a: a[0])
        hi = max(vals, key=lambda a: a[0])
        return lo[0], hi[0], lo[1], hi[1]

    def survives(self, conclusion: str) -> bool:
        return all(self.conclusions[conclusion])

    def to_dict(self) -> dict:
        return {"readings": [list(r) for r in self.readings], "values": self.values,
                "conclusions": self.conclusions, "horizon": self.horizon,
                "settle_threshold": self.settle_threshold, "reused": [list(r) for r in self.reused]}


def run(scenario, *, graphs=tuple(GRAPHS), progress: Callable[[str], None] | None = None,
        backend: str | None = None, workers: int | None = None,
        settle_threshold: float = metrics_mod.DEFAULT_SETTLE_THRESHOLD) -> Sensitivity:
    """Rerun the tables under every reading (see module docstring)."""
    say = progress or (lambda s: None)
    rs = readings(scenario, graphs)
    protos = [c.name for c in scenario.protocols]
    base_keys = {p: _effective(scenario, p) for p in protos}
    base_vals: dict = {}
    values, reused = [], []
    for k, r in enumerate(rs):
        need = [p for p in protos if k == 0 or _effective(r.scenario, p) != base_keys[p]]
        say(f"reading {k + 1}/{len(rs)}: {r.option} = {r.value} ({', '.join(need) or 'nothing'} to run)")
        runs = run_protocols_quiet(r.scenario, need, backend, workers) if need else {}
        per = {}
        for p in protos:
            if p in runs:
                res = runs[p].result
                m = runs[p].metrics
                lo, hi = r.scenario.formation(p, with_faults=False).bounds()
                tr = metrics_mod.transient(res, settle_threshold, bounds=(lo, hi))
                per[p] = {h: float(f(m, tr)) for h, (_, _, f) in HEADLINES.items()}
                per[p]["_conv"] = _conv_ok(m, paperdata.DTILDE_CONVERGENCE_TIME)
            else:
                per[p] = dict(base_vals[p])
                reused.append((k, p))
        if k == 0:
            base_vals = per
        values.append(per)
    concl = {c: [bool(f(v)) for v in values] for c, f in CONCLUSIONS.items()}
    return Sensitivity([(r.option, r.value) for r in rs], values, concl, scenario.sim.horizon,
                       float(settle_threshold), reused)


def run_protocols_quiet(sc, protocols, backend, workers):
    from ..study import run_protocols

    return run_protocols(sc, protocols=protocols, backend=backend, workers=workers)


def spread(values: list[float]) -> float:
    """max / min of positive values (inf when the min is 0 and the max is not)."""
    a = np.asarray(values, float)
    if a.max() == 0:
        return 1.0
    return float(a.max() / a.min()) if a.min() > 0 else float("inf")
