"""Measurement noise generated inside the simulation step: a counter-based hash, then Box-Muller.

See :mod:`symform.faults` (Discretisation) for why it is exact integer arithmetic in doubles.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .kinds import Noise

if TYPE_CHECKING:                                   # pragma: no cover - annotations only
    from .schedule import FaultSchedule

__all__ = ["NOISE_MODULUS", "uniform", "gaussian", "noise_samples", "step_noise"]


#: The prime modulus of the noise hash: every product of two residues stays below 2^53.
NOISE_MODULUS = 67108859.0                     # 2^26 - 5
_MIX = (11.0, 7919.0, 104729.0, 1299709.0)                       # the four rounds of the first draw
_MORE = (15485863.0, 32452843.0, 49979687.0, 3.0, 5.0)           # one round per further draw


def uniform(k, lanes, seed: int, draws: int = 6, fmod=ca.fmod) -> list:
    """``draws`` uniform samples in (0, 1) of step ``k`` for each of ``lanes``: a counter-based hash.

    ``k`` (an integer-valued double, CasADi or NumPy), ``lanes`` (integer-valued doubles, one
    per independent stream: the drones), ``seed`` (an int). Per (step, lane) a chain of exact
    integer operations in doubles modulo the prime :data:`NOISE_MODULUS` ``M``: mix in ``k``,
    the lane and the seed, then four rounds of ``y = (y^2 + c) mod M; y = (48271 y + k + lane) mod M``
    give the first draw and one more round each further draw, ``u = (y + 1/2) / M``. Every
    intermediate is an integer below 2^53, so any backend (the CasADi VM, the generated C,
    NumPy) computes the same integers. ``fmod`` is ``casadi.fmod`` or ``numpy.fmod``.
    Returns a list of ``draws`` arrays shaped like ``lanes``.
    """
    m = NOISE_MODULUS
    s = float(int(seed) % int(m))
    x = fmod(k, m)
    y = fmod(x * 48271.0 + lanes * 69621.0 + (s * 40692.0 + 12345.0), m)
    out = []
    for r, c in enumerate(_MIX + _MORE[:draws - 1]):
        y = fmod(y * y + c, m)
        y = fmod(y * 48271.0 + x + lanes, m)
        if r >= len(_MIX) - 1:                 # after the first four rounds, every round is a draw
            out.append((y + 0.5) / m)
    return out


def gaussian(k, n: int, seed: int, lib=ca):
    """Standard normal samples of step ``k``, shape (6, n): drone i's ``[attitude(3); rates(3)]``.

    Box-Muller on the six draws of :func:`uniform` (lane = drone): draws ``2 q`` and ``2 q + 1``
    give channels ``2 q`` (``r cos``) and ``2 q + 1`` (``r sin``), ``r = sqrt(-2 log u)``. ``lib`` is
    ``casadi`` or ``numpy`` (then ``k`` may be an array of steps, and the result has shape
    (len(k), 6, n)).
    """
    lanes = np.arange(n, dtype=float)
    if lib is ca:
        u = uniform(k, ca.DM(lanes).T, seed)                      # six 1 x n rows
        rows = []
        for q in range(3):
            r = ca.sqrt(-2.0 * ca.log(u[2 * q]))
            a = (2.0 * math.pi) * u[2 * q + 1]
            rows += [r * ca.cos(a), r * ca.sin(a)]
        return ca.vertcat(*rows)
    kk = np.asarray(k, dtype=float)[..., None]
    u = uniform(kk, lanes, seed, fmod=np.fmod)                   # six (..., n)
    rows = []
    for q in range(3):
        r = np.sqrt(-2.0 * np.log(u[2 * q]))
        a = (2.0 * math.pi) * u[2 * q + 1]
        rows += [r * np.cos(a), r * np.sin(a)]
    return np.stack(rows, axis=-2)


def noise_samples(noise: Noise, steps, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The attitude and rate noise of ``steps`` (NumPy, for checks): each shape (len(steps), N, 3).

    The same integers as the simulation's hash; the Box-Muller transcendental functions are
    NumPy's, which may differ from the C library's in the last bit.
    """
    z = gaussian(np.asarray(steps, dtype=float), n, noise.seed, lib=np)      # (s, 6, n)
    z = np.swapaxes(z, 1, 2)                                                   # (s, n, 6)
    return noise.attitude_std * z[..., :3], noise.rate_std * z[..., 3:]


def step_noise(schedule: FaultSchedule, k, n: int):
    """The measurement noise of step ``k``, ``[attitude; rates]`` per drone (MX 6 x N), or ``None``."""
    nz = schedule.noise
    if nz is None:
        return None
    z = gaussian(k, n, nz.seed)
    scale = ca.DM([nz.attitude_std] * 3 + [nz.rate_std] * 3)
    return z * ca.repmat(scale, 1, n)
