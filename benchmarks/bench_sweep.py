"""A Monte Carlo sweep file on 1 and 2 local worker processes, threads, and a Dask LocalCluster.

    python benchmarks/bench_sweep.py [--runs 256] [--horizon 1] [--repeat 1] [--json out.json]

The sweep: the paper scenario, SIDO, ``--runs`` random initial attitudes (``initial.theta``,
spread 0.1 rad, seed 0), ``--horizon`` seconds each (default 1 s = 10 000 RK4 steps),
through :func:`symform.sweep.run_sweep` with its saved runs in a temporary folder (the whole
path a user runs, without figures). Each executor is started fresh for its measurement
(worker start, imports and the closed loop's build in each worker are part of what is timed);
the Dask cluster is timed twice: including its start, and on the running cluster
(``get_executor(pure=False)``: every run computed again). Every table must equal the serial
one exactly (checked). Printed beside each figure: the load average, the cores other processes
kept busy (the Dask workers' and nannies' own CPU, read from ``/proc``, is not counted as
"other": they are not this process's waited-for children), and the median time of one run
measured *inside* its worker (the records' ``wall_s``): a difference there is the run
computing slower, not the executor's overhead between runs. From those, each executor's time
*outside the runs* (its wall minus the runs' own time over its workers: start, scheduling,
workers idle at the end) is printed too, and the Dask overhead computed from it beside the
raw figure: the raw one carries the machine's drift (the same runs took 45 ms and 71 ms minutes
apart on 2026-12-17), the outside-the-runs one does not. ``--repeat K`` measures the whole
set K times, interleaved (the order rotated each time, so that no executor always runs first),
and the verdicts use the median of each executor's walls (on a shared machine one measurement
of each varies by up to 2x); ``--warmup W`` (default 1) runs the whole set W times before,
uncounted: in a fresh process the first executors measured ran about 1.6x slower per run
*inside* their workers (44 vs 71 ms, same code, 2026-12-17), which is not the executors'
overhead.

Before each repetition and at the end, the machine's *parallel ceiling* is measured: the paper's
compiled loop alone in a worker process, then two copies at once; ``2 t_alone / t_together``
bounds what any 2 workers can give CPU-bound runs (2 on two idle independent cores; this VM's
two vCPUs gave less while other tenants of the host were busy). It is printed beside the
2-worker verdict.

Targets (issue 11): 2 workers >= 1.8 x 1 worker; Dask LocalCluster(2) <= 1.15 x 2 local
processes. The Dask target applies to the figure *with its start* (what ``symform sweep
--dask-local 2`` costs a user); the running-cluster figure is printed beside it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from machine import OtherLoad, background  # noqa: E402

SWEEP = """
[sweep]
name = "mc"
mode = "random"
runs = {runs}
seed = 0
protocols = ["SIDO"]
metrics = ["tracking_error_max", "tracking_error_rms", "consistency_error_max", "saturation_violation_pct"]

[set.simulation]
horizon = {horizon!r}

[[axis]]
field = "initial.theta"
spread = 0.1
"""


def _cpu_seconds(pids) -> float:
    """User + system CPU time of processes (``/proc/<pid>/stat``; 0 for one that is gone)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def _dask_pids(ex) -> list:
    """The worker and nanny processes of a Dask executor made by ``make_executor(dask_local=...)``."""
    return [p for pair in ex.client.run(lambda: (os.getpid(), os.getppid())).values() for p in pair
            if p != os.getpid()]


def _run_walls(folder: Path) -> list:
    """The wall time of every run measured inside its worker (the saved records' ``wall_s``)."""
    walls = [json.loads(f.read_text()).get("wall_s") for f in (folder / "runs").glob("*.json")]
    return [w for w in walls if w is not None]


def _one_loop(steps: int) -> float:
    """Wall seconds of the paper's compiled closed loop over ``steps`` steps (in a fresh process)."""
    import numpy as np

    from symform import scenario, simulate as sim

    sc = scenario.paper()
    F = sc.formation("SIDO")
    loop = sim.native_loop(F, sc.sim.dt, sc.sim.sample_every, sc.sim.method, required=True)
    y0 = np.concatenate([F.initial_state(np.full((F.n, 3), 0.05), np.zeros((F.n, 3))), [0.0]])
    loop.run(y0, 100)
    t0 = time.perf_counter()
    loop.run(y0, steps // sc.sim.sample_every)
    return time.perf_counter() - t0


def parallel_ceiling(steps: int = 200_000) -> dict:
    """What 2 workers can give on this machine now: the same compiled loop alone, then 2 at once.

    ``ceiling = 2 t_alone / t_together`` bounds any 2-worker speedup of CPU-bound runs; on 2
    independent idle cores it is 2. Each copy runs in its own process (forked pool), no I/O.
    """
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(2) as pool:
        list(pool.map(_one_loop, [2000, 2000]))                  # start and load both workers
        alone = pool.submit(_one_loop, steps).result()
        together = max(pool.map(_one_loop, [steps, steps]))
    return {"alone_s": alone, "together_s": together, "ceiling": 2 * alone / together}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=256)
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=1, help="measure every executor this many times, interleaved")
    ap.add_argument("--warmup", type=int, default=1,
                    help="whole uncounted repetitions first (the first executors started in a fresh process ran "
                         "1.6x slower per run, measured, on this machine)")
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)

    from symform import native, sweep

    if not native.available():
        print("no C compiler: the compiled path cannot be benchmarked")
        return 1
    sw = sweep.loads_sweep(SWEEP.format(runs=args.runs, horizon=args.horizon))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}; "
          f"{args.runs} runs of {args.horizon:g} s (paper scenario, SIDO), {args.repeat} repetition(s)")
    sweep.run_sweep(sweep.loads_sweep(SWEEP.format(runs=2, horizon=0.01)))       # warm the compile cache
    print(f"other processes kept {background():.2f} cores busy just before (this machine is shared)")

    results: dict[str, list] = {}
    serial = None
    ceilings = []

    def ceiling():
        c = parallel_ceiling()
        ceilings.append(c)
        print(f"  machine now: the compiled loop alone {c['alone_s']:.2f} s, two at once {c['together_s']:.2f} s: "
              f"2 workers can give at most x{c['ceiling']:.2f}", flush=True)

    def timed(label, make, close_after=True, is_dask=False):
        nonlocal serial
        with tempfile.TemporaryDirectory(prefix="symform-bench-sweep-") as tmp:
            pids, before = [], 0.0
            with OtherLoad() as load:
                t0 = time.perf_counter()
                ex, close = make()
                if is_dask:
                    pids = _dask_pids(ex)
                    # a cluster started in this block: all its processes' CPU is its own (born here)
                    before = 0.0 if not close_after else _cpu_seconds(pids)
                try:
                    table = sweep.run_sweep(sw, tmp, executor=ex, figures=False)
                    dask_cpu = _cpu_seconds(pids) - before if is_dask else 0.0
                finally:
                    if close_after:
                        close()
                wall = time.perf_counter() - t0
            walls = _run_walls(Path(tmp))
        run_ms = 1000 * statistics.median(walls) if walls else float("nan")
        workers = 1 if label.endswith("1 worker") else 2
        # what the executor adds to the runs' own time: start, scheduling, idle workers at the end
        outside = wall - sum(walls) / workers
        other = max(0.0, load.cores - dask_cpu / wall)
        if serial is None:
            serial = table
        same = table.rows == serial.rows
        results.setdefault(label, []).append({"wall_s": wall, "runs_per_s": args.runs / wall, "other_cores": other,
                                              "load_average": os.getloadavg()[0], "run_ms_median": run_ms,
                                              "outside_runs_s": outside,
                                              "same_table": same, "failed": len(table.failed)})
        print(f"  {label:34s} {wall:7.2f} s  {args.runs / wall:6.2f} runs/s  one run {run_ms:6.1f} ms  "
              f"outside the runs {outside:5.2f} s  "
              f"other cores {other:.2f}  load {os.getloadavg()[0]:5.2f}{'' if same else '  TABLE DIFFERS'}",
              flush=True)
        return ex, close

    have_dask = not args.no_dask
    if have_dask:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            print("  dask.distributed not installed: pip install 'symform[dask]'")
            have_dask = False
    def dask_pair():
        ex, close = timed("Dask LocalCluster(2), with start", lambda: sweep.make_executor(dask_local=2),
                          close_after=False, is_dask=True)
        try:
            timed("Dask LocalCluster(2), running", lambda: (ex, lambda: None), is_dask=True)
        finally:
            close()

    order = [lambda: timed("processes, 1 worker", lambda: sweep.make_executor("processes", 1)),
             lambda: timed("processes, 2 workers", lambda: sweep.make_executor("processes", 2)),
             lambda: timed("threads, 2", lambda: sweep.make_executor("threads", 2))]
    order += [dask_pair] if have_dask else []
    for rep in range(-args.warmup, args.repeat):
        print("warm-up (not counted)" if rep < 0 else f"repetition {rep + 1}" if args.repeat > 1 else "", flush=True)
        ceiling()
        for k in range(len(order)):                          # rotated: no executor always runs first
            order[(k + max(rep, 0)) % len(order)]()
        if rep < 0:
            results.clear()
            ceilings.clear()
    ceiling()
    return _verdicts(results, args, ceilings)


def _verdicts(results: dict, args, ceilings: list) -> int:
    med = {k: statistics.median(v["wall_s"] for v in vs) for k, vs in results.items()}
    if args.repeat > 1:
        print("\nmedian wall per executor:")
        for k, w in med.items():
            walls = ", ".join(f"{v['wall_s']:.2f}" for v in results[k])
            print(f"  {k:34s} {w:7.2f} s   ({walls})")
    s2 = med["processes, 1 worker"] / med["processes, 2 workers"]
    print()
    cap = statistics.median(c["ceiling"] for c in ceilings)
    print(f"{'PASS' if s2 >= 1.8 else 'FAIL'}  2 workers / 1 worker >= 1.8: x{s2:.2f}  (this machine's ceiling, "
          f"measured around each repetition: x{cap:.2f}, range {min(c['ceiling'] for c in ceilings):.2f}-"
          f"{max(c['ceiling'] for c in ceilings):.2f}; the sweep reaches {100 * s2 / cap:.0f} % of it)")
    verdicts = {"speedup_2_over_1": s2, "parallel_ceiling": cap, "ceilings": ceilings}
    if "Dask LocalCluster(2), running" in med:
        for k in ("with start", "running"):
            o = med[f"Dask LocalCluster(2), {k}"] / med["processes, 2 workers"] - 1
            verdicts[f"dask_overhead_{k.replace(' ', '_')}"] = o
            target = "the target's figure" if k == "with start" else "for comparison"
            print(f"{'PASS' if o <= 0.15 else 'FAIL'}  Dask LocalCluster(2) ({k}; {target}) over 2 local processes "
                  f"<= 15 %: {100 * o:+.1f} %")
        # the same comparison with the machine's drift taken out: what each executor adds outside the
        # runs' own time (measured inside the workers), over the 2 processes' whole wall
        out_med = {k: statistics.median(v["outside_runs_s"] for v in vs) for k, vs in results.items()}
        for k in ("with start", "running"):
            o = (out_med[f"Dask LocalCluster(2), {k}"] - out_med["processes, 2 workers"]) / med["processes, 2 workers"]
            verdicts[f"dask_overhead_outside_runs_{k.replace(' ', '_')}"] = o
            print(f"      Dask ({k}) outside the runs, minus the 2 processes', over their wall: {100 * o:+.1f} % "
                  f"({out_med[f'Dask LocalCluster(2), {k}']:.2f} s vs {out_med['processes, 2 workers']:.2f} s; "
                  f"the runs' own speed drifts on this machine, this does not)")
    same = all(v["same_table"] for vs in results.values() for v in vs)
    print(f"all tables equal the first: {same}; load average now {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"results": results, "medians": med, "verdicts": verdicts,
                                               "load_average": os.getloadavg()}, indent=1))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
