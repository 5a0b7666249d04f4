"""Per-step cost of symform's simulation path against hand-written C and NumPy, N = 4 ... 1024.

    python benchmarks/bench_step.py [--sizes 4 32 256 1024] [--quick] [--json out.json]

For each N (graph: ``benchmarks/graphs.py``; SIDO, Omega_id' exact, RK4, dt = 1e-4 s, state
and signals stored every 10 steps, per-step metrics accumulated - the same work in all three):

1. symbolic build + C generation + gcc + load of symform's run function, into a fresh
   temporary cache (so the compile is really measured);
2. a correctness check before any timing: symform (compiled), the C baseline and the NumPy
   baseline integrate the same trajectory from the same random initial attitudes;
3. the per-step cost of symform's compiled loop and of the C baseline, interleaved, best of
   several repetitions, by the calling thread's CPU time (this machine is shared: CPU time is
   what the other load disturbs least; wall times are printed too); symform's whole
   ``simulate()`` call (result assembly included) and its VM path where that is practical;
4. the NumPy baseline over fewer steps.

Everything is measured in this one run; the ratios are what the targets of issue 5 are
about. Nothing is tuned per N: the same settings for every size.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from baseline_c import CBaseline  # noqa: E402
from baseline_numpy import NumpyBaseline  # noqa: E402
from graphs import sparse_dag  # noqa: E402
from machine import OtherLoad  # noqa: E402

DT = 1e-4
EVERY = 10
#: Trajectory check: max |x_a - x_b| over the attitudes, rates and auxiliary states (rad,
#: rad/s), after CHECK_STEPS steps: same formulas, other evaluation order. The sliding-mode
#: states (eta, the differentiator) are printed but not held to it: at t = 0 the consistent
#: observer start makes mu_1 exactly 0 in exact arithmetic, so sgn(mu_1) is decided by
#: round-off and differs between implementations - by dt/3 in eta per such stage.
CHECK_TOL = 1e-9
CHECK_FIELDS = ("theta", "omega", "xi_theta", "xi_omega")


def scenario_for(n: int):
    from symform import law, model, scenario

    base = scenario.paper()
    rng = np.random.default_rng(n)
    return base.with_(topology=sparse_dag(n), drones=(model.PAPER_DRONE,) * n, gains=(law.PAPER_GAINS,) * n,
                      theta0=rng.uniform(-0.05, 0.05, (n, 3)), omega0=np.zeros((n, 3)))


def steps_for(n: int, seconds: float) -> int:
    """Steps that take about ``seconds`` at ~0.8 us per drone-step (a multiple of EVERY)."""
    return EVERY * max(20, int(math.ceil(seconds / (0.8e-6 * n) / EVERY)))


def measure(n: int, quick: bool) -> dict:
    from symform import native, simulate as sim_mod

    out = {"n": n}
    sc = scenario_for(n)
    out["graph"] = {"edges": int(np.count_nonzero(sc.topology.adjacency)), "longest_path": sc.topology.longest_path,
                    "pinned": int(np.count_nonzero(sc.topology.pinning))}
    # 1. build and compile, into an empty cache
    with tempfile.TemporaryDirectory(prefix="symform-bench-cache-") as tmp:
        os.environ["SYMFORM_CACHE"] = tmp
        native.clear_memory_cache()
        t0 = time.perf_counter()
        F = sc.formation("SIDO")
        loop = sim_mod.compile_native(F, DT, EVERY, "rk4")     # what native_loop compiles
        info = loop.info
        t_sym = time.perf_counter() - t0 - info.generate_s - info.compile_s - info.load_s
        out["build"] = {"symbolic_s": t_sym, "generate_c_s": info.generate_s, "gcc_s": info.compile_s,
                        "load_s": info.load_s, "source_bytes": info.source_bytes,
                        "total_s": t_sym + info.generate_s + info.compile_s + info.load_s}
        # keep the library: it is loaded, the folder goes when this block ends
        x0 = F.initial_state(sc.theta0, sc.omega0)
        y0 = np.concatenate([x0, [0.0]])
        cb = CBaseline(sc.topology)
        nb = NumpyBaseline(sc.topology)

        # 2. the same trajectory, before any timing
        blk = F.layout.block
        cols = np.concatenate([np.arange(blk.size)[blk.slice(f)] for f in CHECK_FIELDS])

        def diff(a, b):
            d = np.abs(np.asarray(a) - np.asarray(b)).reshape(n, blk.size)
            return float(d[:, cols].max()), float(d.max())

        n_chk = 500 if n <= 256 else 200
        _, (Y, _, _) = loop.run(y0, n_chk // EVERY)
        c = cb.run(x0, DT, n_chk, EVERY)
        out["check_c"], out["check_c_all_states"] = diff(Y[-1, :-1], c["x"][-1])
        n_np = 50 if n <= 256 else 20
        p = nb.run(x0, DT, n_np, EVERY)
        out["check_numpy"], out["check_numpy_all_states"] = diff(loop.run(y0, n_np // EVERY)[1][0][-1, :-1],
                                                                 p["x"][-1])
        if max(out["check_c"], out["check_numpy"]) > CHECK_TOL:
            raise SystemExit(f"N = {n}: the baselines do not compute symform's trajectory "
                             f"(C {out['check_c']:.2e}, NumPy {out['check_numpy']:.2e} > {CHECK_TOL:g})")

        # 3. symform compiled vs C, interleaved, best of reps
        steps = steps_for(n, 0.15 if quick else 0.5)
        reps = 3 if quick else 11                 # pairs: the median of 11 is steadier on a shared VM than of 7
        chunks = steps // EVERY
        outs = [np.zeros((chunks, k)) for k in loop.sizes]
        cout = cb.outputs(chunks)
        best = {"symform_cpu": np.inf, "symform_wall": np.inf, "c_cpu": np.inf, "c_wall": np.inf}
        pairs = []
        load = OtherLoad().__enter__()
        for _ in range(reps):
            c0, w0 = time.thread_time(), time.perf_counter()
            loop.run(y0, chunks, outs)
            s_cpu = time.thread_time() - c0
            best["symform_cpu"] = min(best["symform_cpu"], s_cpu)
            best["symform_wall"] = min(best["symform_wall"], time.perf_counter() - w0)
            r = cb.run(x0, DT, steps, EVERY, cout)
            best["c_cpu"] = min(best["c_cpu"], r["cpu"])
            best["c_wall"] = min(best["c_wall"], r["wall"])
            pairs.append(s_cpu / r["cpu"])
        load.__exit__(None, None, None)
        out["other_cores_while_timing"] = load.cores
        per = {k: v / steps for k, v in best.items()}
        # symform's whole simulate() call, warm (result assembly, allocation, final signals)
        sim_best = np.inf
        for _ in range(2):
            w0 = time.perf_counter()
            sim_mod.simulate(F, x0, dt=DT, horizon=steps * DT, sample_every=EVERY, backend="native")
            sim_best = min(sim_best, time.perf_counter() - w0)
        per["simulate_wall"] = sim_best / steps
        # the VM path, where its mapaccum is cheap enough to build (its build time grows with
        # the stored output: ~1 us per stored number)
        if n <= 32:
            vm_steps = EVERY * 100
            sim_vm = sim_mod._sim_function(F, DT, EVERY, vm_steps // EVERY, "rk4")
            vm_best = np.inf
            for _ in range(3):
                c0 = time.thread_time()
                sim_vm(y0)
                vm_best = min(vm_best, time.thread_time() - c0)
            per["vm_cpu"] = vm_best / vm_steps
        # 4. NumPy
        np_steps = 200 if n <= 32 else (50 if n <= 256 else 20)
        np_best = min(nb.run(x0, DT, np_steps, EVERY)["cpu"] for _ in range(2))
        per["numpy_cpu"] = np_best / np_steps
    out["per_step_s"] = per
    out["steps_timed"] = steps
    # the ratio of each back-to-back pair, then the median: robust to load that comes and
    # goes on a shared machine; the ratio of the two best times is printed beside it
    out["ratio_symform_over_c"] = float(np.median(pairs))
    out["ratio_symform_over_c_best_times"] = per["symform_cpu"] / per["c_cpu"]
    out["ratio_pairs"] = pairs
    out["ratio_numpy_over_symform"] = per["numpy_cpu"] / per["symform_cpu"]
    out["sim_seconds_per_wall_second"] = DT / per["symform_wall"]
    out["per_drone_step_s"] = per["symform_cpu"] / n
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 32, 256, 1024])
    ap.add_argument("--quick", action="store_true", help="shorter timings (the tests use this)")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    import casadi

    from symform import native

    if not native.available():
        print("no C compiler: the compiled path (and the C baseline) cannot be benchmarked")
        return 1
    cc = native.compiler()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.processor() or platform.platform()}; "
          f"load average {os.getloadavg()[0]:.2f}; {cc[1]}; CasADi {casadi.__version__}; flags {' '.join(native.FLAGS)}")
    print(f"closed loop: SIDO, Omega_id' exact, RK4, dt = {DT:g} s, sampled every {EVERY} steps, per-step metrics")
    rows = []
    for n in args.sizes:
        print(f"N = {n} ...", flush=True)
        rows.append(measure(n, args.quick))
    print()
    print("symform/C: median over back-to-back pairs (ratio of the best times in brackets); times: best, "
          "thread CPU time")
    print("   N | edges | build+gcc s | symform us/step |  C us/step |     symform/C | VM us/step | NumPy us/step "
          "| NumPy/symform | simulate() us/step | sim s per wall s | per drone us | other cores")
    for r in rows:
        p, b = r["per_step_s"], r["build"]
        vm = f"{p['vm_cpu'] * 1e6:10.1f}" if "vm_cpu" in p else "         —"
        print(f"{r['n']:4d} | {r['graph']['edges']:5d} | {b['total_s']:5.2f} ({b['gcc_s']:4.2f}) | "
              f"{p['symform_cpu'] * 1e6:15.2f} | {p['c_cpu'] * 1e6:10.2f} | "
              f"{r['ratio_symform_over_c']:5.3f} ({r['ratio_symform_over_c_best_times']:5.3f}) | {vm} | "
              f"{p['numpy_cpu'] * 1e6:13.0f} | {r['ratio_numpy_over_symform']:13.0f} | {p['simulate_wall'] * 1e6:18.2f} | "
              f"{r['sim_seconds_per_wall_second']:16.4f} | {r['per_drone_step_s'] * 1e6:12.3f} | "
              f"{r['other_cores_while_timing']:.2f}")
    print()
    by = {r["n"]: r for r in rows}
    verdicts = []
    for r in rows:
        verdicts.append((f"symform/C <= 1.15 at N = {r['n']}", r["ratio_symform_over_c"] <= 1.15,
                         f"{r['ratio_symform_over_c']:.3f}"))
    if 4 in by:
        verdicts.append(("NumPy/symform >= 50 at N = 4", by[4]["ratio_numpy_over_symform"] >= 50,
                         f"{by[4]['ratio_numpy_over_symform']:.0f}"))
    if 32 in by and 1024 in by:
        lin = by[1024]["per_drone_step_s"] / by[32]["per_drone_step_s"]
        verdicts.append(("per-drone cost N=1024 / N=32 <= 1.25", lin <= 1.25, f"{lin:.3f}"))
    if 1024 in by:
        verdicts.append(("build + compile < 10 s at N = 1024", by[1024]["build"]["total_s"] < 10,
                         f"{by[1024]['build']['total_s']:.2f} s"))
    for what, ok, val in verdicts:
        print(f"{'PASS' if ok else 'FAIL'}  {what}: {val}")
    print(f"check: symform vs C and vs NumPy, same {'/'.join(CHECK_FIELDS)} to "
          f"{max(max(r['check_c'], r['check_numpy']) for r in rows):.1e} (tolerance {CHECK_TOL:g}); all states to "
          f"{max(max(r['check_c_all_states'], r['check_numpy_all_states']) for r in rows):.1e} "
          f"(sgn(mu_1) decided by round-off at t = 0, see CHECK_TOL)")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "verdicts": [list(v) for v in verdicts],
                                               "load_average": os.getloadavg()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
