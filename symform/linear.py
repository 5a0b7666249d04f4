"""The linear error system of the closed loop, per drone and for the network (python-control).

With the observer error ``D~ = D^ - D`` and the saturation excess ``Delta U = sat(U) - U`` as
*inputs*, the transformed errors of the paper's law obey, exactly (``exact`` Omega_id' mode),
per drone ``i`` and axis ``k`` (derived as Jacobians and proved in SymPy by
:func:`symform.verify.lyapunov.derive`; ``A`` is :func:`symform.stability.error_matrix`)::

    z = (E~_theta, xi_theta, E~_omega, xi_omega),   z' = A z + B w,   w = (D~, Delta U),
    B = [[0, 0], [0, 0], [-1, 0], [0, g]],           g = 1 / J_k,

and without the auxiliary system (IDO, COM) ``z = (E~_theta, E~_omega)``, ``B = [[0, 0], [-1, g]]``
(saturation is then not compensated: ``+ G Delta U`` in ``E~_omega'``). The output is
``y = E~_theta + xi_theta`` (``E~_theta`` without the auxiliary system): stacking the drones,
the definition of ``E~_theta`` gives ``y = ((L + B) (x) I_3) (Theta - 1 (x) Theta_0)``, so the
tracking error is

    Theta_i - Theta_0 = sum_j [(L + B)^{-1}]_ij y_j          (Lemma 4, corrected for xi_theta),

an algebraic identity (no inequality) under Assumption 4. The drones' ``z`` are decoupled in
the ``exact`` mode (each drone's law cancels its neighbours' true accelerations), so the
network is the block-diagonal of the drones followed by the static map ``(L + B)^{-1} (x) I_3``.

Not covered: the ``estimated`` and ``none`` modes (their ``z'`` has neighbour inputs; see
:func:`symform.verify.lyapunov.derive`) and formations with faults.

:func:`axis_system`, :func:`drone_system` and :func:`network_system` return
:class:`control.StateSpace` objects with named signals (``dtilde_2_roll``,
``delta_u_2_roll``, ``track_err_2_roll``: python-control allows no dots in names); :func:`signals_from_result` reads the same
``z``, ``w`` and tracking error from a simulation, in the same order.
"""
from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from .errors import ParameterError
from .layout import AXES
from .stability import error_matrix

__all__ = ["axis_matrices", "axis_system", "drone_system", "network_system", "ErrorSignals",
           "signals_from_result", "output_map", "Z_FIELDS"]

#: The state fields of one drone's error system, with and without the auxiliary system.
Z_FIELDS = {True: ("e_theta", "xi_theta", "e_omega", "xi_omega"), False: ("e_theta", "e_omega")}


def axis_matrices(k_theta: float, k_omega: float, p_theta: float, p_omega: float, c: float, g: float,
                  antisat: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, B, C)`` of one drone and axis (module docstring).

    Parameters
    ----------
    k_theta, k_omega, p_theta, p_omega : float
        The axis' gains (1/s).
    c : float
        ``sum_j a_ij + b_i0``.
    g : float
        ``1 / J_k`` (rad / (N m s^2)).
    antisat : bool
        With the auxiliary system (4 states) or without (2 states).

    Returns
    -------
    A : ndarray (n, n); B : ndarray (n, 2), inputs ``(D~, Delta U)``; C : ndarray (1, n), output ``y``.
    """
    A = error_matrix(k_theta, k_omega, p_theta, p_omega, c, antisat=antisat)
    if antisat:
        B = np.array([[0.0, 0.0], [0.0, 0.0], [-1.0, 0.0], [0.0, g]])     # E~_omega' -= D~; xi_omega' += G dU
        C = np.array([[1.0, 1.0, 0.0, 0.0]])                              # y = E~_theta + xi_theta
    else:
        B = np.array([[0.0, 0.0], [-1.0, g]])                             # E~_omega' += -D~ + G dU
        C = np.array([[1.0, 0.0]])
    return A, B, C


def axis_system(k_theta, k_omega, p_theta, p_omega, c, g, antisat: bool = True, *, drone: int = 1,
                axis: str = "roll") -> control.StateSpace:
    """One drone's and axis' error system as a named :class:`control.StateSpace` (inputs ``D~``, ``Delta U``)."""
    A, B, C = axis_matrices(k_theta, k_omega, p_theta, p_omega, c, g, antisat)
    tag = f"_{drone}_{axis}"
    return control.ss(A, B, C, np.zeros((1, 2)), inputs=[f"dtilde{tag}", f"delta_u{tag}"],
                      outputs=[f"y{tag}"], states=[f"{f}{tag}" for f in Z_FIELDS[antisat]],
                      name=f"error_system_{drone}_{axis}")


def _check(scenario, protocol: str):
    cfg = scenario.protocol(protocol)
    if scenario.faults:
        raise ParameterError("scenario.faults: the linear error system covers the fault-free loop only; "
                             f"received {len(scenario.faults)} fault(s) (use scenario.with_(faults=()))")
    return cfg


def drone_system(scenario, drone: int, protocol: str = "SIDO") -> control.StateSpace:
    """Drone ``drone``'s (1-based) error system, 3 axes: inputs ``dtilde_<i>_<axis>``, ``delta_u_<i>_<axis>``, outputs ``y_<i>_<axis>``."""
    cfg = _check(scenario, protocol)
    if not (isinstance(drone, (int, np.integer)) and 1 <= drone <= scenario.n):
        raise ParameterError(f"drone: expected an integer in 1..{scenario.n}, received {drone!r}")
    i = int(drone) - 1
    g, d, c = scenario.gains[i], scenario.drones[i], float(scenario.topology.gain_sum[i])
    parts = [axis_system(g.k_theta[k], g.k_omega[k], g.p_theta[k], g.p_omega[k], c, 1.0 / d.inertia[k],
                         cfg.antisat, drone=drone, axis=a) for k, a in enumerate(AXES)]
    A = _blkdiag([p.A for p in parts])
    B = _blkdiag([p.B for p in parts])
    C = _blkdiag([p.C for p in parts])
    # reorder inputs as (dtilde.roll, .pitch, .yaw, delta_u.roll, ...)
    perm = [2 * k for k in range(3)] + [2 * k + 1 for k in range(3)]
    B = B[:, perm]
    tag = f"_{drone}"
    return control.ss(A, B, C, np.zeros((3, 6)),
                      inputs=[f"dtilde{tag}_{a}" for a in AXES] + [f"delta_u{tag}_{a}" for a in AXES],
                      outputs=[f"y{tag}_{a}" for a in AXES],
                      states=[s for p in parts for s in p.state_labels], name=f"drone{drone}_error_system")


def output_map(topology) -> np.ndarray:
    """``(L + B)^{-1} (x) I_3``: from the stacked ``y`` (drone-major, axis-minor) to ``Theta - Theta_0``."""
    M = np.linalg.inv(topology.l_plus_b)
    return np.kron(M, np.eye(3))


def network_system(scenario, protocol: str = "SIDO") -> control.StateSpace:
    """The formation's error system: inputs ``dtilde_<i>_<axis>`` then ``delta_u_<i>_<axis>``; outputs ``track_err_<i>_<axis>``.

    ``track_err_<i>_<axis> = Theta_ik - Theta_0k`` (rad); states are the drones' ``z`` (module docstring).
    """
    _check(scenario, protocol)
    n = scenario.n
    drones = [drone_system(scenario, i + 1, protocol) for i in range(n)]
    A = _blkdiag([s.A for s in drones])
    Bd = _blkdiag([s.B[:, :3] for s in drones])
    Bu = _blkdiag([s.B[:, 3:] for s in drones])
    C = output_map(scenario.topology) @ _blkdiag([s.C for s in drones])
    lab = [f"_{i + 1}_{a}" for i in range(n) for a in AXES]
    return control.ss(A, np.hstack([Bd, Bu]), C, np.zeros((3 * n, 6 * n)),
                      inputs=[f"dtilde{t}" for t in lab] + [f"delta_u{t}" for t in lab],
                      outputs=[f"track_err{t}" for t in lab],
                      states=[s for d in drones for s in d.state_labels], name=f"{scenario.name}_error_system")


def _blkdiag(mats) -> np.ndarray:
    rows = sum(m.shape[0] for m in mats)
    cols = sum(m.shape[1] for m in mats)
    out = np.zeros((rows, cols))
    r = c = 0
    for m in mats:
        out[r:r + m.shape[0], c:c + m.shape[1]] = m
        r += m.shape[0]
        c += m.shape[1]
    return out


@dataclass(frozen=True)
class ErrorSignals:
    """``z``, ``w`` and the tracking error of a run, in :func:`network_system`'s order (the *result*).

    Attributes
    ----------
    time : ndarray (n_s,)
    z : ndarray (n_s, n_z)
        The network's state (drone by drone, axis by axis, :data:`Z_FIELDS` within an axis).
    dtilde, delta_u : ndarray (n_s, N, 3)
        ``D^ - D`` (rad/s^2) and ``sat(U) - U`` (N m) at the samples.
    track_err : ndarray (n_s, N, 3)
        ``Theta_i - Theta_0`` (rad).
    """

    time: np.ndarray
    z: np.ndarray
    dtilde: np.ndarray
    delta_u: np.ndarray
    track_err: np.ndarray


def signals_from_result(result, antisat: bool = True) -> ErrorSignals:
    """Read ``z``, ``w`` and ``Theta - Theta_0`` from a :class:`~symform.simulate.SimulationResult`."""
    fields = [result.signal(f) for f in Z_FIELDS[antisat]]            # each (n_s, N, 3)
    z = np.stack(fields, axis=-1)                                     # (n_s, N, 3, n_f)
    z = z.reshape(z.shape[0], -1)
    dtilde = result.signal("d_hat") - result.signal("d")
    delta_u = result.signal("u_sat") - result.signal("u_cmd")
    err = result.state("theta") - result.signal("theta0")[:, None, :]
    return ErrorSignals(result.time, z, dtilde, delta_u, err)
