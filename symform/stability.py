"""The largest stable step of the explicit fixed-step methods for a closed loop ("dt too large").

The linearised error dynamics
-----------------------------
Along the closed loop of the paper's law, per drone ``i`` and axis ``k``, the transformed
errors obey (exactly, in the ``exact`` Omega_id' mode, with the observer error ``D~`` and the
saturation excess ``Delta U`` as inputs ``w``)::

    d/dt (E~_theta, xi_theta, E~_omega, xi_omega) = A z + B w,

    A = [[-K_theta,        0,        c,        0],
         [       0, -P_theta,        0,        c],
         [      -c,       2c, -K_omega,        0],
         [       0,       -c,        0, -P_omega]],      c = sum_j a_ij + b_i0,

and, without the auxiliary system (IDO, COM), ``z = (E~_theta, E~_omega)`` with
``A = [[-K_theta, c], [-c, -K_omega]]``. ``A`` is derived (as Jacobians) and the identity
proved in SymPy by :func:`symform.verify.lyapunov.derive`; it is written out here so that the
check costs microseconds, and ``tests/test_stability.py`` compares the two at random
parameter values. The map from the drones' ``(Theta, Omega, xi)`` to the ``z`` of every drone
is linear and, under Assumption 4, invertible (``C^{-1} (L + B)`` is nonsingular); explicit
Runge-Kutta methods commute with linear changes of coordinates, so a fixed step is stable
for this part of the loop exactly when ``lambda dt`` lies in the method's stability region
for every eigenvalue ``lambda`` of every drone's ``A``.

Not covered: the leader (a forcing term, no mode), the Coriolis terms (cancelled by the
law), the saturation (it bounds the torque but not the auxiliary state it feeds) and the
observer and differentiator (slow gains; their sliding-mode terms chatter with an amplitude
that shrinks with dt rather than setting a stability limit; that is what
:func:`symform.study.step_check` measures).

Faults (:mod:`symform.faults`): switches and link losses change ``c_i`` while they act, so
the limit is the minimum over every graph a schedule puts in force (``step_limit(...,
faults=...)``); a drone that receives from nobody holds its attitude and adds no mode; where
some followers cannot be reached, ``C^{-1}(L + B)`` is singular and its null directions are
neutral (``lambda = 0``, stable at any step). A delay makes the loop a delay equation and an
actuator fault makes the law's cancellation inexact: neither is covered by this check.

The stability regions
---------------------
The methods of :mod:`symform.simulate` applied to ``x' = lambda x`` multiply ``x`` by
``R(lambda dt)`` per step, with ``R(z) = 1 + z`` (Euler) and ``R(z) = 1 + z + z^2/2 + z^3/6 +
z^4/24`` (classical RK4). A step ``h`` is stable when ``|R(lambda h')| <= 1`` for every
``h' <= h``; on the negative real axis that is ``|lambda h| <= 2`` (Euler) and
``|lambda h| <= 2.785293563...`` (RK4, the real root of ``x^3 - 4 x^2 + 12 x - 24``); on the
imaginary axis Euler is never stable and RK4 up to ``|lambda h| = 2 sqrt 2``. For a complex
``lambda`` the bound along its ray is the first positive root of the polynomial
``|R(lambda h)|^2 - 1`` in ``h`` where it turns positive (:func:`step_bound`).
"""
from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from .errors import ParameterError, StabilityWarning, outside_symform
from .layout import AXES

__all__ = ["STABILITY_POLYNOMIALS", "REAL_AXIS_LIMIT", "error_matrix", "step_bound", "Mode", "StepLimit",
           "step_limit", "scenario_step_limit", "check_scenario"]

#: Coefficients (ascending powers of z) of each explicit method's stability function R(z).
STABILITY_POLYNOMIALS = {
    "euler": (1.0, 1.0),
    "rk4": (1.0, 1.0, 1 / 2, 1 / 6, 1 / 24),
}

#: |lambda h| allowed on the negative real axis, for messages (RK4: real root of x^3 - 4x^2 + 12x - 24).
REAL_AXIS_LIMIT = {"euler": 2.0, "rk4": 2.785293563405282}

def error_matrix(k_theta: float, k_omega: float, p_theta: float, p_omega: float, c: float,
                 antisat: bool = True) -> np.ndarray:
    """``A`` of the linearised error dynamics of one drone and axis (module docstring).

    Parameters
    ----------
    k_theta, k_omega, p_theta, p_omega : float
        The axis' diagonal gains K_Theta, K_Omega, P_Theta, P_Omega (1/s).
    c : float
        ``sum_j a_ij + b_i0`` of the drone (the graph weights' sum, dimensionless).
    antisat : bool
        With the auxiliary system: ``z = (E~_theta, xi_theta, E~_omega, xi_omega)``, shape (4, 4);
        without: ``z = (E~_theta, E~_omega)``, shape (2, 2).

    Returns
    -------
    numpy.ndarray, shape (4, 4) or (2, 2), 1/s
    """
    if not antisat:
        return np.array([[-k_theta, c], [-c, -k_omega]], dtype=float)
    return np.array([[-k_theta, 0.0, c, 0.0],           # E~_theta' = -K_theta E~_theta + c E~_omega
                     [0.0, -p_theta, 0.0, c],           # xi_theta' = -P_theta xi_theta + c xi_omega
                     [-c, 2 * c, -k_omega, 0.0],        # E~_omega' = -K_omega E~_omega - c E~_theta + 2 c xi_theta
                     [0.0, -c, 0.0, -p_omega]],         # xi_omega' = -P_omega xi_omega - c xi_theta
                    dtype=float)


def _check_method(method: str) -> str:
    if method not in STABILITY_POLYNOMIALS:
        raise ParameterError(f"method: expected one of {', '.join(map(repr, STABILITY_POLYNOMIALS))} "
                             f"(fixed-step explicit methods), received {method!r}")
    return method


def step_bound(eigenvalue: complex, method: str = "rk4") -> float:
    """Largest ``h >= 0`` with ``|R(eigenvalue * h')| <= 1`` for every ``h'`` in ``[0, h]``.

    Parameters
    ----------
    eigenvalue : complex
        A mode ``lambda`` of the linearised loop, 1/s.
    method : str
        ``"rk4"`` or ``"euler"`` (:data:`STABILITY_POLYNOMIALS`).

    Returns
    -------
    float
        The bound in s: ``inf`` for ``lambda = 0``, ``0.0`` when no positive step is stable
        (``Re lambda > 0``, or Euler on the imaginary axis).
    """
    a = np.asarray(STABILITY_POLYNOMIALS[_check_method(method)], dtype=complex)
    lam = complex(eigenvalue)
    if not (math.isfinite(lam.real) and math.isfinite(lam.imag)):
        raise ParameterError(f"eigenvalue: expected a finite complex number, received {eigenvalue!r}")
    size = abs(lam)
    if size == 0.0:
        return math.inf
    mu = lam / size                                        # unit direction; r = |lambda| h
    coef = a * mu ** np.arange(len(a))                     # R(mu r) = sum coef_k r^k
    p = np.convolve(coef, np.conj(coef)).real              # |R(mu r)|^2, ascending powers of r
    p[0] -= 1.0                                            # |R|^2 - 1, which vanishes at r = 0
    q = np.trim_zeros(p[1:], "b")                          # (|R|^2 - 1) / r

    def excess(r):
        return float(np.polynomial.polynomial.polyval(r, p))

    lead = next(x for x in q if abs(x) > 1e-14)            # the sign of |R|^2 - 1 just after r = 0
    if lead > 0:                                           # |R| grows at once: Re lambda > 0, or Euler on iR
        return 0.0
    roots = np.polynomial.polynomial.polyroots(q) if len(q) > 1 else np.array([])
    cand = sorted(r.real for r in roots if abs(r.imag) <= 1e-9 * max(1.0, abs(r)) and r.real > 1e-12)
    for r in cand:                                         # first root where |R| - 1 turns positive
        if excess(r * (1 + 1e-7)) > 0:
            return r / size
    return math.inf   # pragma: no cover - |R| grows without bound along the ray, so a crossing exists


@dataclasses.dataclass(frozen=True)
class Mode:
    """One eigenvalue of one drone's error dynamics on one axis, with its step bound."""

    drone: int            # 1-based
    axis: str             # roll, pitch, yaw
    eigenvalue: complex   # 1/s
    dt_max: float         # s
    block: str            # "tracking errors (E~_theta, E~_omega)" or "auxiliary system (xi_theta, xi_omega)"
    gains: tuple          # (K_theta, K_omega, P_theta, P_omega, c) of the drone and axis
    interval: tuple | None = None   # (start, end) s of the fault mode whose graph gives c; None: the whole run


@dataclasses.dataclass(frozen=True)
class StepLimit:
    """The largest stable fixed step of one method for one closed loop (the *result*).

    Attributes
    ----------
    method : str
    dt_max : float
        Largest stable step, s (the minimum over every drone, axis and mode).
    limiting : Mode
        The mode that sets ``dt_max``.
    fastest : Mode
        The mode of largest ``|lambda|`` (usually the limiting one).
    modes : tuple of Mode
        Every mode, drone by drone and axis by axis.
    """

    method: str
    dt_max: float
    limiting: Mode
    fastest: Mode
    modes: tuple

    def stable(self, dt: float) -> bool:
        """Whether the step ``dt`` (s) is within the limit."""
        return dt <= self.dt_max

    def message(self, dt: float | None = None, *, field: str = "dt") -> str:
        """A sentence naming the step, the limit and the mode that sets it.

        Parameters
        ----------
        dt : float, optional
            The step to compare (s); without it, the limit alone is described.
        field : str
            The name of the step in the message (``simulation.dt`` for scenarios).

        Returns
        -------
        str
        """
        m = self.limiting
        pairs = {(x.drone, x.axis) for x in self.modes
                 if math.isclose(x.dt_max, m.dt_max, rel_tol=1e-12)} - {(m.drone, m.axis)}
        where = f"drone {m.drone}, {m.axis}"
        if m.interval is not None:
            a, b = m.interval
            where += f", while the graph in force from t = {a:g} s" + ("" if math.isinf(b) else f" to {b:g} s")
            where += " holds"
        if pairs:
            where += f", and {len(pairs)} more drone/axis pair{'s' if len(pairs) > 1 else ''}"
        kt, ko, pt, po, c = m.gains
        gains = (f"K_theta = {kt:g}, K_omega = {ko:g}" if m.block.startswith("tracking")
                 else f"P_theta = {pt:g}, P_omega = {po:g}") + f", c = {c:g}"
        fastest = m is self.fastest or m.eigenvalue == self.fastest.eigenvalue
        mode = (f"{'the closed loop' + chr(39) + 's fastest mode' if fastest else 'the mode'} lambda = "
                f"{_fmt_complex(m.eigenvalue)} 1/s ({where}; {m.block} with {gains})")
        if not fastest:
            mode += f" (the fastest, lambda = {_fmt_complex(self.fastest.eigenvalue)} 1/s, lies deeper in the region)"
        region = (f"{self.method}'s stability region |R(lambda dt)| <= 1 (|lambda dt| <= "
                  f"{REAL_AXIS_LIMIT[self.method]:.4g} on the negative real axis)")
        limit = f"the stability limit of the explicit {self.method} method, dt <= {self.dt_max:.4g} s, set by {mode}"
        if dt is None:
            return limit[0].upper() + limit[1:] + f": lambda dt must stay in {region}."
        z = _fmt_complex(m.eigenvalue * dt)
        if dt > self.dt_max:
            return (f"{field} = {dt:g} s exceeds {limit}: lambda dt = {z} lies outside {region}, so the "
                    f"simulation will most likely diverge. Use dt <= {self.dt_max:.4g} s or smaller gains.")
        return f"{field} = {dt:g} s is within {limit}: lambda dt = {z} lies in {region}."


def _fmt_complex(z: complex) -> str:
    z = complex(z)
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z.real)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g} {'+' if z.imag >= 0 else '-'} {abs(z.imag):.4g}i"


def step_limit(topology, gains, method: str = "rk4", *, antisat: bool = True, faults=None,
               horizon: float = math.inf) -> StepLimit:
    """The largest stable fixed step of ``method`` for the loop of ``topology`` and ``gains``.

    Parameters
    ----------
    topology : symform.graph.Topology
        Gives ``c_i = sum_j a_ij + b_i0`` of each drone.
    gains : symform.law.Gains or sequence of Gains (one per drone)
    method : str
        ``"rk4"`` or ``"euler"``.
    antisat : bool
        Include the auxiliary system's modes (protocols with anti-saturation, e.g. SIDO).
    faults : symform.faults.FaultSchedule, optional
        Switches and link losses change ``c_i`` while they act (each drone's law uses the
        weights it receives): the modes of every graph the schedule puts in force before
        ``horizon`` count, each tagged with its interval (:attr:`Mode.interval`). A drone that
        receives from nobody (``c_i = 0``) holds its attitude and has no such mode. Not
        covered: a delay (the loop is then a delay equation) and actuator faults (the law's
        cancellation is then inexact) - see the module docstring.

    Returns
    -------
    StepLimit
    """
    from .graph import Topology
    from .law import Gains

    _check_method(method)
    if not isinstance(topology, Topology):
        raise ParameterError(f"topology: expected a symform.graph.Topology, received {type(topology).__name__}")
    per = (gains,) * topology.n if isinstance(gains, Gains) else tuple(gains)
    if len(per) != topology.n or not all(isinstance(g, Gains) for g in per):
        raise ParameterError(f"gains: expected one Gains or {topology.n} (one per drone), received "
                             f"{[type(g).__name__ for g in per]}")
    if faults is None or len(faults.modes) == 1:
        graphs = [(None, topology.gain_sum)]
    else:
        graphs = [((m.start, m.end), m.in_degree + m.pinning) for m in faults.modes if m.start < horizon]
    cache: dict = {}
    modes = []
    for interval, c in graphs:
        modes += _modes(per, c, method, antisat, interval, cache)
    limiting = min(modes, key=lambda m: m.dt_max)
    fastest = max(modes, key=lambda m: abs(m.eigenvalue))
    return StepLimit(method, limiting.dt_max, limiting, fastest, tuple(modes))


def _modes(per, c, method: str, antisat: bool, interval, cache: dict) -> list:
    """Every drone's and axis's modes for the gain sums ``c`` (drones with ``c_i = 0`` skipped)."""
    modes = []
    for i, g in enumerate(per):
        if c[i] == 0.0:
            continue
        for k, axis in enumerate(AXES):
            key = (g.k_theta[k], g.k_omega[k], g.p_theta[k], g.p_omega[k], float(c[i]))
            if key not in cache:
                A = error_matrix(*key, antisat=antisat)
                if antisat:
                    # z = (E~_theta, xi_theta, E~_omega, xi_omega): xi does not hear E~ (that block of A
                    # is 0), so A is block-triangular and its modes are those of the two diagonal blocks
                    e, x = [0, 2], [1, 3]
                    assert not np.any(A[np.ix_(x, e)])
                    blocks = [("tracking errors (E~_theta, E~_omega)", A[np.ix_(e, e)]),
                              ("auxiliary system (xi_theta, xi_omega)", A[np.ix_(x, x)])]
                else:
                    blocks = [("tracking errors (E~_theta, E~_omega)", A)]
                cache[key] = [(name, lam, step_bound(lam, method))
                              for name, M in blocks for lam in np.linalg.eigvals(M)]
            modes += [Mode(i + 1, axis, complex(lam), h, name, key, interval) for name, lam, h in cache[key]]
    return modes


def scenario_step_limit(scenario) -> StepLimit | None:
    """:func:`step_limit` of a scenario's graph, gains and method; ``None`` for ``cvodes`` (variable step).

    With faults, every graph a switch or link loss puts in force before the horizon counts.

    The auxiliary system's modes count when any of the scenario's protocols has it.
    """
    method = scenario.sim.method
    if method not in STABILITY_POLYNOMIALS:
        return None
    antisat = any(c.antisat for c in scenario.protocols)
    schedule = None
    if scenario.faults:
        from .faults import FaultSchedule

        schedule = FaultSchedule(scenario.faults, scenario.topology)
    return step_limit(scenario.topology, scenario.gains, method, antisat=antisat, faults=schedule,
                      horizon=scenario.sim.horizon)


def check_scenario(scenario, *, stacklevel: int | None = None) -> StepLimit | None:
    """Warn (:class:`~symform.errors.StabilityWarning`) when the scenario's ``dt`` exceeds the limit.

    Parameters
    ----------
    scenario : symform.scenario.Scenario
    stacklevel : int, optional
        Passed to :func:`warnings.warn`; default: the first caller outside symform.

    Returns
    -------
    StepLimit or None
        The limit (``None`` for ``cvodes``), whether or not it warned.
    """
    lim = scenario_step_limit(scenario)
    if lim is not None and not lim.stable(scenario.sim.dt):
        warnings.warn(f"scenario {scenario.name!r}: " + lim.message(scenario.sim.dt, field="simulation.dt"),
                      StabilityWarning, stacklevel=outside_symform() if stacklevel is None else stacklevel + 1)
    return lim

