"""Provenance: every parameter and number the paper gives, traced to the expressions it enters.

Computed from the symbolic model itself: for each parameter symbol of the law's parameter
vector (:attr:`symform.law.DroneLaw.params`) the expression graph of every named expression
of the law (``e_theta``, ``omega_id``, ``u_cmd``, ...) and of every state derivative is asked
whether it depends on that symbol (:func:`casadi.depends_on`); the leader's and disturbance's
numbers are the constants of their own expression graphs, traced through the law's ``theta0``
and ``d`` inputs. A drone parameter that never reaches the parameter vector (changing it leaves
the numbers the closed loop sees unchanged) is reported as entering nothing.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import casadi as ca
import numpy as np

from ..law import PROTOCOLS, DroneLaw
from ..layout import AXES

__all__ = ["Trace", "provenance", "constants"]


@dataclass(frozen=True)
class Trace:
    """Where one of the paper's numbers goes.

    ``item``: the paper's name (``J_x``); ``value``: as the scenario holds it; ``symbol``: the
    model's parameter label(s); ``enters``: protocol -> names of the law's expressions and state
    derivatives (``x'.omega``) that depend on it; empty everywhere means it enters nothing.
    """

    item: str
    value: str
    symbol: str
    enters: dict
    note: str = ""

    @property
    def enters_nothing(self) -> bool:
        return not any(self.enters.values())

    def to_dict(self) -> dict:
        return {"item": self.item, "value": self.value, "symbol": self.symbol,
                "enters": {k: list(v) for k, v in self.enters.items()}, "note": self.note,
                "enters_nothing": self.enters_nothing}


def _named(law: DroneLaw) -> dict:
    out = {k: v for k, v in law.expr.items() if isinstance(v, ca.SX) and k != "xdot"}
    for k, v in law.expr["xdot_parts"].items():
        out[f"x'.{k}"] = v
    return out


def _depends(law: DroneLaw, sym) -> list[str]:
    return sorted(k for k, e in _named(law).items() if e.numel() and ca.depends_on(e, sym))


def constants(fun: ca.Function) -> list[float]:
    """The numeric constants of an SX function's expression graph (sorted, unique)."""
    if not fun.is_a("SXFunction"):
        fun = fun.expand()
    vals = {fun.instruction_constant(k) for k in range(fun.n_instructions()) if fun.instruction_id(k) == ca.OP_CONST}
    return sorted(vals)


def provenance(scenario, protocols=("SIDO", "IDO", "COM")) -> list[Trace]:
    """Trace every parameter of ``scenario`` (the paper's numbers) to the expressions it enters."""
    laws = {}
    for name in protocols:
        cfg = scenario.protocol(name) if name in [c.name for c in scenario.protocols] else PROTOCOLS[name]
        laws[name] = DroneLaw(cfg, scenario.differentiator)
    drone, gains = scenario.drones[0], scenario.gains[0]
    out = []

    def trace(item, value, field_name, k=None, note=""):
        enters = {}
        for name, law in laws.items():
            if field_name not in law.params:
                enters[name] = []
                continue
            sym = law.sym[field_name]
            sym = sym[k] if k is not None and sym.numel() > 1 else sym
            enters[name] = _depends(law, sym)
        label = field_name + (f".{AXES[k]}" if k is not None else "")
        out.append(Trace(item, value, label, enters, note))

    for k, ax in enumerate(AXES):
        trace(f"J ({ax})", f"{drone.inertia[k]:g} N m s^2/rad", "inertia", k)
    for k, ax in enumerate(AXES):
        trace(f"torque bounds ({ax})", f"[{drone.u_lower[k]:g}, {drone.u_upper[k]:g}] N m", "u_lower", k)
        trace(f"  upper ({ax})", f"{drone.u_upper[k]:g} N m", "u_upper", k)
    # drone parameters that never reach the parameter vector
    law0 = next(iter(laws.values()))
    base = law0.param_vector(drone, gains, 1.0, 1.0)
    for f in fields(drone):
        if f.name in ("inertia", "u_lower", "u_upper"):
            continue
        v = getattr(drone, f.name)
        try:
            changed = law0.param_vector(replace(drone, **{f.name: v * 2 + 1}), gains, 1.0, 1.0)
        except (TypeError, ValueError):
            continue
        if np.array_equal(changed, base):
            out.append(Trace(f.name, f"{v:g}", "(none)", {n: [] for n in laws},
                             "changing it leaves the closed loop's parameter vector unchanged"))
    names = {"k_theta": "K_Theta", "k_omega": "K_Omega", "p_theta": "P_Theta", "p_omega": "P_Omega",
             "h1": "h1", "h2": "h2"}
    for fld, paper_name in names.items():
        trace(f"{paper_name} (roll)", f"{getattr(gains, fld)[0]:g}", fld, 0)
    rho = scenario.differentiator.rho_array
    for k in range(rho.shape[0]):
        trace(f"rho_{k} (roll)", f"{rho[k, 0]:g}", f"rho{k}", 0,
              note=f"gain_index = {scenario.differentiator.gain_index!r}")
    trace("graph: sum_j a_ij", "per drone", "deg")
    trace("graph: b_i0", "per drone", "b")
    # leader and disturbance: their constants, and what their symbols enter
    t = ca.SX.sym("t")
    lead_c = constants(ca.Function("theta0", [t], [scenario.leader.casadi(t)]))
    enters = {n: sorted(set(_depends(law, law.sym["theta0"])) | set(_depends(law, law.sym["dtheta0"]))
                        | set(_depends(law, law.sym["ddtheta0"]))) for n, law in laws.items()}
    out.append(Trace("leader Theta_0(t)", ", ".join(f"{c:g}" for c in lead_c), "theta0, dtheta0, ddtheta0", enters,
                     "constants of the leader's expression graph"))
    dist_c = constants(scenario.disturbance.function())
    enters = {n: _depends(law, law.sym["d"]) for n, law in laws.items()}
    out.append(Trace("disturbance D_i", ", ".join(f"{c:g}" for c in dist_c), "d", enters,
                     "constants of the disturbance's expression graph"))
    return out
