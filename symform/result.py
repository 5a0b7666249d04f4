"""The result of a simulation (the *result*): :class:`SimulationResult`, queried by name, saved in open formats.

Produced by :func:`symform.simulate.simulate` (and re-exported there); read back with
:meth:`SimulationResult.load`.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ParameterError, ResultFileError
from .layout import FormationLayout
from .metrics import agg_block

__all__ = ["SimulationResult"]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Decimated trace and per-interval aggregates of one run (the *result*).

    Attributes
    ----------
    time : ndarray, shape (n_s,)
        Sample times (s): the start of every stored interval, and the horizon.
    x : ndarray, shape (n_s, n_x)
        Flat states at the sample times (layout :attr:`layout`).
    signals : ndarray, shape (n_s, n_sig)
        Output signals at the sample times (layout :attr:`signal_layout`).
    aggregates : ndarray, shape (n_s - 1, 9 N)
        Per-interval accumulations of :data:`symform.metrics.AGG_BLOCK`.
    steps_per_chunk : ndarray, shape (n_s - 1,)
        Integration steps aggregated in each interval.
    meta : dict
        Method, dt, horizon, protocol, law options, wall time, versions, scenario.
    """

    time: np.ndarray
    x: np.ndarray
    signals: np.ndarray
    aggregates: np.ndarray
    steps_per_chunk: np.ndarray
    layout: FormationLayout
    signal_layout: FormationLayout
    meta: dict

    # -------------------------------------------------------------- queries
    @property
    def n(self) -> int:
        return self.layout.n

    @property
    def protocol(self) -> str:
        return self.meta.get("protocol", "")

    @property
    def dt(self) -> float:
        return float(self.meta["dt"])

    @property
    def horizon(self) -> float:
        return float(self.meta["horizon"])

    @property
    def chunk_edges(self) -> np.ndarray:
        return self.time

    @property
    def agg_layout(self) -> FormationLayout:
        return FormationLayout(agg_block(self.signal_layout.block), self.n)

    def state(self, name: str) -> np.ndarray:
        """State field of every drone, shape (n_s, N, size)."""
        return self.layout.get(self.x, name)

    def signal(self, name: str) -> np.ndarray:
        """Signal of every drone, shape (n_s, N, size), or a shared signal, shape (n_s, size)."""
        return self.signal_layout.get(self.signals, name)

    def aggregate(self, name: str) -> np.ndarray:
        """Per-interval aggregate, shape (n_s - 1, N, size)."""
        return self.agg_layout.get(self.aggregates, name)

    def __getitem__(self, label: str) -> np.ndarray:
        """One scalar series by label, e.g. ``'theta[2].roll'`` (state) or ``'u_cmd[1].yaw'`` (signal)."""
        try:
            return self.x[:, self.layout.label_index(label)]
        except KeyError:
            return self.signals[:, self.signal_layout.label_index(label)]

    def truncated(self, n_samples: int) -> "SimulationResult":
        """The first ``n_samples`` samples (for saving what a failed run computed)."""
        n_samples = max(int(n_samples), 1)
        return SimulationResult(self.time[:n_samples], self.x[:n_samples], self.signals[:n_samples],
                                self.aggregates[:n_samples - 1], self.steps_per_chunk[:n_samples - 1],
                                self.layout, self.signal_layout, dict(self.meta, truncated=True))

    # -------------------------------------------------------------- files
    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``path.npz`` (arrays) and ``path.json`` (metadata and layouts), each atomically.

        Each file is written to a temporary name and renamed into place
        (:func:`symform.fileio.atomic_write`), the JSON last; the JSON records the SHA-256 of
        the npz, so :meth:`load` detects a pair from two different saves (one interrupted
        between the two renames).
        """
        import hashlib
        import io

        from .fileio import write_bytes, write_text

        npz, js = _paths(path)
        npz.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez_compressed(buf, time=self.time, x=self.x, signals=self.signals,
                            aggregates=self.aggregates, steps_per_chunk=self.steps_per_chunk)
        data = buf.getvalue()
        write_bytes(npz, data)
        doc = {"format": "symform-result", "version": 1, "meta": self.meta,
               "layout": self.layout.to_dict(), "signal_layout": self.signal_layout.to_dict(),
               "arrays": {"time": "s", "x": self.layout.labels(), "signals": self.signal_layout.labels()},
               "npz_sha256": hashlib.sha256(data).hexdigest()}
        write_text(js, json.dumps(doc, indent=1, default=_json_default))
        return npz, js

    @classmethod
    def load(cls, path: str | Path) -> "SimulationResult":
        """Read a result written by :meth:`save`."""
        npz, js = _paths(path)
        path = npz.with_name(npz.name[:-4])
        for p in (npz, js):
            if not p.exists():
                raise ResultFileError(f"cannot load result {path}: expected {npz.name} and {js.name}, "
                                      f"{p.name} is missing")
        try:
            doc = json.loads(js.read_text())
        except json.JSONDecodeError as exc:
            raise ResultFileError(f"{js}: expected JSON written by symform, received invalid JSON ({exc})") from None
        if doc.get("format") != "symform-result":
            raise ResultFileError(f"{js}: expected format 'symform-result', received {doc.get('format')!r}")
        if "npz_sha256" in doc:
            import hashlib

            digest = hashlib.sha256(npz.read_bytes()).hexdigest()
            if digest != doc["npz_sha256"]:
                raise ResultFileError(f"cannot load result {path}: expected {npz.name} with SHA-256 "
                                      f"{doc['npz_sha256'][:16]}… as recorded in {js.name}, received one with "
                                      f"{digest[:16]}… (the two files come from different saves)")
        with np.load(npz, allow_pickle=False) as d:
            arrays = {k: d[k] for k in ("time", "x", "signals", "aggregates", "steps_per_chunk")}
        return cls(layout=FormationLayout.from_dict(doc["layout"]),
                   signal_layout=FormationLayout.from_dict(doc["signal_layout"]), meta=doc["meta"], **arrays)

    def to_csv(self, path: str | Path, what: str = "all") -> Path:
        """Write a CSV with a ``time`` column and one column per label (``what``: states, signals, all)."""
        if what not in ("states", "signals", "all"):
            raise ParameterError(f"what: expected 'states', 'signals' or 'all', received {what!r}")
        cols, labels = [self.time[:, None]], ["time"]
        if what in ("states", "all"):
            cols.append(self.x)
            labels += self.layout.labels()
        if what in ("signals", "all"):
            cols.append(self.signals)
            labels += ["sig:" + s if what == "all" and s in labels else s for s in self.signal_layout.labels()]
        from .fileio import atomic_write

        table = np.hstack(cols)
        return atomic_write(Path(path), lambda fh: np.savetxt(fh, table, delimiter=",", header=",".join(labels),
                                                              comments="", fmt="%.17g"))


def _paths(path) -> tuple[Path, Path]:
    """``run`` or ``run.npz`` or ``run.json`` -> (``run.npz``, ``run.json``); dots elsewhere in the name are kept."""
    path = Path(path)
    stem = path.name[:-4] if path.name.endswith(".npz") else path.name[:-5] if path.name.endswith(".json") else path.name
    return path.with_name(stem + ".npz"), path.with_name(stem + ".json")


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"cannot store {type(o).__name__} in result metadata")
