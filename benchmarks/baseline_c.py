"""The hand-written C baseline (``baseline.c``): compile into a temporary folder, run by ctypes.

The same closed loop as symform's SIDO formation in the exact ``Omega_id'`` mode (acyclic
graphs), RK4, per-step metrics; its outputs use symform's layouts so the benchmark can
check that both compute the same trajectory before comparing their speed.
"""
from __future__ import annotations

import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from symform import law, model, observer

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "baseline.c"
FLAGS = ["-O3", "-ffp-contract=off", "-shared", "-fPIC", "-fno-semantic-interposition"]  # as symform.native
NX, NSIG, NSHARED, NAGG = 30, 40, 7, 19

_d3 = ctypes.c_double * 3


class _Loop(ctypes.Structure):
    _fields_ = [("n", ctypes.c_int), ("order", ctypes.POINTER(ctypes.c_int)),
                ("ptr", ctypes.POINTER(ctypes.c_int)), ("idx", ctypes.POINTER(ctypes.c_int)),
                ("w", ctypes.POINTER(ctypes.c_double)), ("b", ctypes.POINTER(ctypes.c_double))] + [
        (name, _d3) for name in ("J", "lo", "hi", "kth", "kom", "pth", "pom", "h1", "h2", "g0", "g1", "g2")]


_LIB = None
_TMP = None


def library():
    """Compile ``baseline.c`` once per process (into a temporary folder) and load it."""
    global _LIB
    if _LIB is None:
        global _TMP
        _TMP = tempfile.TemporaryDirectory(prefix="symform-bench-c-")   # removed at exit
        so = Path(_TMP.name) / "baseline.so"
        subprocess.run(["gcc", *FLAGS, str(SOURCE), "-o", str(so), "-lm"], check=True)
        lib = ctypes.CDLL(str(so))
        lib.baseline_run.restype = ctypes.c_int
        lib.baseline_run.argtypes = [ctypes.POINTER(_Loop), ctypes.c_void_p, ctypes.c_double, ctypes.c_long,
                                     ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                     ctypes.c_void_p]
        lib.baseline_work_size.restype = ctypes.c_long
        lib.baseline_work_size.argtypes = [ctypes.c_int]
        _LIB = lib
    return _LIB


class CBaseline:
    """The C closed loop for one topology (the paper's drone, gains and differentiator)."""

    def __init__(self, topology, drone: model.DroneParams = model.PAPER_DRONE, gains: law.Gains = law.PAPER_GAINS,
                 diff: observer.DifferentiatorConfig = observer.PAPER_DIFFERENTIATOR):
        if not topology.is_acyclic:
            raise ValueError("the C baseline solves the exact mode in topological order: acyclic graphs only")
        if diff.order != 2 or diff.form != "recursive" or diff.output != "z1":
            raise ValueError("the C baseline implements the order-2 recursive differentiator with output z1")
        self.n = n = topology.n
        A = topology.adjacency
        ptr, idx, w = [0], [], []
        for i in range(n):
            js = np.nonzero(A[i] > 0)[0]
            idx += js.tolist()
            w += A[i, js].tolist()
            ptr.append(len(idx))
        self._keep = [np.array(topology.topological_order, dtype=np.intc), np.array(ptr, dtype=np.intc),
                      np.array(idx or [0], dtype=np.intc), np.array(w or [0.0]), np.array(topology.pinning, float)]
        o, p, i_, w_, b = self._keep
        L = _Loop()
        L.n = n
        L.order = o.ctypes.data_as(ctypes.POINTER(ctypes.c_int))
        L.ptr = p.ctypes.data_as(ctypes.POINTER(ctypes.c_int))
        L.idx = i_.ctypes.data_as(ctypes.POINTER(ctypes.c_int))
        L.w = w_.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        L.b = b.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        g = diff.gains(diff.rho_array)
        vals = {"J": drone.inertia, "lo": drone.u_lower, "hi": drone.u_upper, "kth": gains.k_theta,
                "kom": gains.k_omega, "pth": gains.p_theta, "pom": gains.p_omega, "h1": gains.h1, "h2": gains.h2,
                "g0": g[0], "g1": g[1], "g2": g[2]}
        for name, v in vals.items():
            setattr(L, name, _d3(*map(float, v)))
        self._loop = L
        self.lib = library()
        self.work = np.zeros(self.lib.baseline_work_size(n))

    def outputs(self, n_chunks: int) -> dict:
        """Output arrays for :meth:`run` (reuse them to time the loop without page faults)."""
        n = self.n
        return {"x": np.zeros((n_chunks + 1, NX * n)), "signals": np.zeros((n_chunks, NSIG * n + NSHARED)),
                "agg": np.zeros((n_chunks, NAGG * n))}

    def run(self, x0, dt: float, n_steps: int, sample_every: int, out: dict | None = None) -> dict:
        """Simulate; returns states, signals and aggregates (symform's layouts) and the times.

        ``wall`` and ``cpu`` (thread CPU time) cover the C call only.
        """
        if n_steps % sample_every:
            raise ValueError("sample_every must divide n_steps")
        n_chunks = n_steps // sample_every
        x = np.array(x0, dtype=float).copy()
        out = out or self.outputs(n_chunks)
        xs, sigs, aggs = out["x"], out["signals"], out["agg"]
        c0 = time.thread_time()
        t0 = time.perf_counter()
        rc = self.lib.baseline_run(ctypes.byref(self._loop), x.ctypes.data, float(dt), int(sample_every),
                                   int(n_chunks), xs.ctypes.data, sigs.ctypes.data, aggs.ctypes.data,
                                   self.work.ctypes.data)
        wall = time.perf_counter() - t0
        cpu = time.thread_time() - c0
        return {"x": xs, "signals": sigs, "agg": aggs, "wall": wall, "cpu": cpu, "status": rc}


def write_params(path, cb: "CBaseline", x0, dt: float, n_steps: int, sample_every: int) -> None:
    """The parameter file of ``baseline_main.c`` (the C loop as its own process) for ``cb``."""
    o, p, i_, w_, b = cb._keep
    nnz = int(p[-1])
    L = cb._loop
    vals = [cb.n, repr(float(dt)), sample_every, n_steps // sample_every, *o.tolist(), *p.tolist(), nnz,
            *i_[:nnz].tolist(), *map(repr, w_[:nnz].tolist()), *map(repr, b.tolist())]
    for name in ("J", "lo", "hi", "kth", "kom", "pth", "pom", "h1", "h2", "g0", "g1", "g2"):
        vals += [repr(float(v)) for v in getattr(L, name)]
    vals += [repr(float(v)) for v in np.asarray(x0, dtype=float)]
    Path(path).write_text(" ".join(str(v) for v in vals) + "\n")


def build_main(folder) -> Path:
    """Compile ``baseline_main.c`` (with ``baseline.c``) into ``folder``; returns the executable."""
    exe = Path(folder) / "baseline_main"
    subprocess.run(["gcc", "-O3", "-ffp-contract=off", "-I", str(HERE), str(HERE / "baseline_main.c"),
                    "-o", str(exe), "-lm"], check=True)
    return exe
