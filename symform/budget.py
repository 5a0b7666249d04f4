"""What a command will cost before it runs: stored samples (bytes) and wall time, with stated limits.

``horizon = 1e9`` used to end in ``Unable to allocate 880. TiB`` after the symbolic build; now
the command works the size out from the scenario alone and refuses, naming the fields, before
anything is built or allocated. The constants are measured, and say where from:

- values stored per sample (state + signals + per-chunk aggregates) for the paper's law:
  30 state values per drone (SIDO, the largest), 40 signals per drone + 7 shared, 19
  aggregates per drone, measured on 1, 4 and 8 drones (``tests/test_budget.py`` checks the
  formula against the real layout). Faults with delays add state: for them it is a lower bound.
- seconds per drone and integration step: compiled path 8.5e-7 s (``reports/paper/metrics.json``:
  SIDO, 200 000 steps x 4 drones in 0.68 s on an idle 2-core machine); CasADi's virtual machine
  about 9x that (3.9e-5 against 4.4e-6 s measured side by side on a loaded machine). A loaded
  machine is several times slower: the estimate is an order of magnitude, said as such.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ScenarioError

__all__ = ["Estimate", "estimate", "check", "LIMIT_BYTES", "LIMIT_SECONDS", "human_bytes", "human_seconds"]

#: Bytes of stored samples one command may keep (all its runs together) without ``--force``.
LIMIT_BYTES = 4 * 2**30
#: Estimated wall time one command may take without ``--force``.
LIMIT_SECONDS = 24 * 3600.0
#: Above this estimated run time a command prints the estimate before it starts.
ANNOUNCE_SECONDS = 30.0

STATE_PER_DRONE = 30
SIGNALS_PER_DRONE, SIGNALS_SHARED = 40, 7
AGGREGATES_PER_DRONE = 19
SECONDS_PER_DRONE_STEP = {"native": 8.5e-7, "vm": 7.7e-6}


def human_bytes(n: float) -> str:
    """``1.5 GiB``, ``355 MiB``, ``12 kiB``, ``80 B``."""
    for unit, size in (("PiB", 2**50), ("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("kiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def human_seconds(s: float) -> str:
    """``3 s``, ``4.2 min``, ``5.1 h``, ``3.2e+03 days``."""
    if s < 90:
        return f"{s:.2g} s"
    if s < 5400:
        return f"{s / 60:.2g} min"
    if s < 48 * 3600:
        return f"{s / 3600:.2g} h"
    return f"{s / 86400:.2g} days"


@dataclass(frozen=True)
class Estimate:
    """The cost of ``runs`` simulations of a scenario: samples, bytes, seconds (all runs together)."""

    runs: int
    drones: int
    steps: int
    sample_every: int
    samples: int
    values_per_sample: int
    bytes: int
    seconds: float
    backend: str

    @property
    def bytes_per_run(self) -> int:
        return self.bytes // max(self.runs, 1)

    def words(self) -> str:
        return (f"{self.runs} run(s) of {self.steps:.4g} steps x {self.drones} drones, {self.samples:.4g} samples "
                f"x {self.values_per_sample} values x 8 bytes = {human_bytes(self.bytes)} in memory, about "
                f"{human_seconds(self.seconds)} ({self.backend} path, an order-of-magnitude estimate)")

    def csv_bytes(self) -> int:
        """Size of the CSV of one run: about 24 characters per value (``%.17g`` and a comma)."""
        return self.samples * self.values_per_sample * 24


def estimate(scenario, runs: int, *, dt: float | None = None, backend: str = "native") -> Estimate:
    """The cost of ``runs`` runs of ``scenario`` (at step ``dt``, default the scenario's).

    Computed from the scenario's numbers alone: nothing is built or allocated.
    """
    sim = scenario.sim
    step = sim.dt if dt is None else dt
    every = max(1, int(round(sim.sample_every * sim.dt / step)))
    steps = int(round(sim.horizon / step))
    samples = steps // every + 1
    n = scenario.n
    values = (STATE_PER_DRONE + SIGNALS_PER_DRONE + AGGREGATES_PER_DRONE) * n + SIGNALS_SHARED
    rate = SECONDS_PER_DRONE_STEP["vm" if backend == "vm" else "native"]
    return Estimate(runs, n, steps, every, samples, values, runs * samples * values * 8,
                    runs * steps * n * rate, "virtual-machine" if backend == "vm" else "compiled")


def check(scenario, runs: int, *, dt: float | None = None, backend: str = "native", force: bool = False,
          limit_bytes: float = LIMIT_BYTES, limit_seconds: float = LIMIT_SECONDS, where: str = "scenario") -> Estimate:
    """:func:`estimate`, refusing (:class:`~symform.errors.ScenarioError`) beyond the limits unless ``force``.

    The message names ``simulation.horizon`` and ``simulation.sample_every``, what they would cost,
    the limit, and what would fit (the largest horizon, the smallest ``sample_every``) or ``--force``.
    """
    e = estimate(scenario, runs, dt=dt, backend=backend)
    if force:
        return e
    sim = scenario.sim
    problems = []
    if e.bytes > limit_bytes:
        fit_every = math.ceil(sim.sample_every * e.bytes / limit_bytes)
        fit_horizon = sim.horizon * limit_bytes / e.bytes
        problems.append(
            f"simulation.horizon = {sim.horizon:g} s with simulation.sample_every = {sim.sample_every}: expected "
            f"at most {human_bytes(limit_bytes)} of stored samples, received {e.words()}; use a horizon of at "
            f"most {fit_horizon:.3g} s, or sample_every >= {max(fit_every, sim.sample_every + 1)}, or --force")
    if e.seconds > limit_seconds:
        problems.append(
            f"simulation.horizon = {sim.horizon:g} s at dt = {sim.dt:g} s: expected at most "
            f"{human_seconds(limit_seconds)} of computing, received about {human_seconds(e.seconds)} "
            f"({e.runs} run(s) of {e.steps:.4g} steps x {e.drones} drones); shorten the horizon or use --force")
    if problems:
        raise ScenarioError(f"{where}: " + "; ".join(problems))
    return e
