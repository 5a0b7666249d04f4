"""Wall time of the main job, ``symform report``, with a warm cache.

    python benchmarks/bench_report.py [--repeat 2] [--json out.json]

Runs ``symform report`` (the paper scenario: 9 runs of 200 000 - 400 000 steps, the figures
and the Markdown) into a temporary folder: once to warm the compiled-library cache (its
time is printed as "cold or partly cold"), then ``--repeat`` times warm, the protocols of
each study run side by side (the default), and once with one protocol at a time
(``run_protocols(workers=1)``) for comparison. Target: under 60 s warm.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from machine import OtherLoad  # noqa: E402

SERIAL = ("import functools, sys; from symform import study, cli; from symform.report import paper; "
          "paper.run_protocols = functools.partial(study.run_protocols, workers=1); sys.exit(cli.main(sys.argv[1:]))")


def run(out: Path, serial: bool = False) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-c", SERIAL] if serial else [sys.executable, "-m", "symform.cli"]
    with OtherLoad() as load:
        t = time.perf_counter()
        subprocess.run(cmd + ["report", "--out", str(out)], check=True, env=env, cwd=ROOT,
                       stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t
    return wall, load.cores


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    out = {}
    with tempfile.TemporaryDirectory(prefix="symform-bench-report-") as tmp:
        tmp = Path(tmp)
        w, _ = run(tmp / "warmup")
        print(f"symform report, cold or partly cold cache: {w:.1f} s")
        warm = []
        for k in range(args.repeat):
            w, other = run(tmp / f"warm{k}")
            warm.append(w)
            print(f"symform report, warm cache, protocols side by side: {w:.1f} s "
                  f"(other processes kept {other:.2f} cores busy; the report's own worker threads are not 'other')")
        ws, other = run(tmp / "serial", serial=True)
        print(f"symform report, warm cache, one protocol at a time:     {ws:.1f} s (other processes: {other:.2f} cores)")
        out = {"warm_s": warm, "serial_s": ws, "cores": os.cpu_count()}
    best = min(warm)
    print(f"{'PASS' if best < 60 else 'FAIL'}  symform report under 60 s with a warm cache: {best:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
