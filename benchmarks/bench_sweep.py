"""A Monte Carlo sweep file on 1 and 2 local worker processes, threads, and a Dask LocalCluster.

    python benchmarks/bench_sweep.py [--runs 256] [--horizon 1] [--json out.json]

The sweep: the paper scenario, SIDO, ``--runs`` random initial attitudes (``initial.theta``,
spread 0.1 rad, seed 0), ``--horizon`` seconds each (default 1 s = 10 000 RK4 steps),
through :func:`symform.sweep.run_sweep` with its saved runs in a temporary folder (the whole
path a user runs, without figures). Each executor is started fresh for its measurement
(worker start, imports and the closed loop's build in each worker are part of what is timed);
the Dask cluster is timed twice: including its start, and on the running cluster
(``get_executor(pure=False)``: every run computed again). Every table must equal the serial
one exactly (checked). Printed beside each figure: the cores other processes kept busy.

Targets (issue 11): 2 workers >= 1.8 x 1 worker; Dask LocalCluster(2) <= 1.15 x 2 local processes.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=256)
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)

    from symform import native, sweep

    if not native.available():
        print("no C compiler: the compiled path cannot be benchmarked")
        return 1
    sw = sweep.loads_sweep(SWEEP.format(runs=args.runs, horizon=args.horizon))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}; "
          f"{args.runs} runs of {args.horizon:g} s (paper scenario, SIDO)")
    sweep.run_sweep(sweep.loads_sweep(SWEEP.format(runs=2, horizon=0.01)))       # warm the compile cache
    print(f"other processes kept {background():.2f} cores busy just before (this machine is shared)")

    results = {}
    serial = None

    def timed(label, make, close_after=True):
        nonlocal serial
        with tempfile.TemporaryDirectory(prefix="symform-bench-sweep-") as tmp:
            with OtherLoad() as load:
                t0 = time.perf_counter()
                ex, close = make()
                try:
                    table = sweep.run_sweep(sw, tmp, executor=ex, figures=False)
                finally:
                    if close_after:
                        close()
                wall = time.perf_counter() - t0
        if serial is None:
            serial = table
        same = table.rows == serial.rows
        results[label] = {"wall_s": wall, "runs_per_s": args.runs / wall, "other_cores": load.cores,
                          "same_table": same, "failed": len(table.failed)}
        print(f"  {label:34s} {wall:7.2f} s  {args.runs / wall:6.2f} runs/s  other cores {load.cores:.2f}"
              f"{'' if same else '  TABLE DIFFERS'}", flush=True)
        return ex, close

    timed("processes, 1 worker", lambda: sweep.make_executor("processes", 1))
    timed("processes, 2 workers", lambda: sweep.make_executor("processes", 2))
    timed("threads, 2", lambda: sweep.make_executor("threads", 2))
    if not args.no_dask:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            print("  dask.distributed not installed: pip install 'symform[dask]'")
        else:
            ex, close = timed("Dask LocalCluster(2), with start", lambda: sweep.make_executor(dask_local=2),
                              close_after=False)
            try:
                timed("Dask LocalCluster(2), running", lambda: (ex, lambda: None))
            finally:
                close()
    r = results
    s2 = r["processes, 1 worker"]["wall_s"] / r["processes, 2 workers"]["wall_s"]
    print()
    print(f"{'PASS' if s2 >= 1.8 else 'FAIL'}  2 workers / 1 worker >= 1.8: x{s2:.2f}")
    verdicts = {"speedup_2_over_1": s2}
    if "Dask LocalCluster(2), running" in r:
        for k in ("with start", "running"):
            o = r[f"Dask LocalCluster(2), {k}"]["wall_s"] / r["processes, 2 workers"]["wall_s"] - 1
            verdicts[f"dask_overhead_{k.replace(' ', '_')}"] = o
            print(f"{'PASS' if o <= 0.15 else 'FAIL'}  Dask LocalCluster(2) ({k}) over 2 local processes "
                  f"<= 15 %: {100 * o:+.1f} %")
    print(f"all tables equal the first: {all(v['same_table'] for v in r.values())}")
    if args.json:
        Path(args.json).write_text(json.dumps({"results": r, "verdicts": verdicts,
                                               "load_average": os.getloadavg()}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
