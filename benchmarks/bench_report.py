"""Wall time of the main job, ``symform report``, with a warm cache.

    python benchmarks/bench_report.py [--repeat 2] [--json out.json]

Runs ``symform report`` (the paper scenario: 9 runs of 200 000 - 400 000 steps, the figures
and the Markdown) into a temporary folder: once to warm the compiled-library cache (its
time is printed as "cold or partly cold"), then ``--repeat`` times warm, the protocols of
each study run side by side (the default), and once with one protocol at a time
(``run_protocols(workers=1)``) for comparison; then once more under cProfile, to say where
the time goes (the largest cumulative times of symform's own functions, and the imports).
Target (issue 11): 15 s warm on this 2-core machine.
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


def _env() -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    # bytecode as an installed package has it, kept outside the source tree
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.setdefault("PYTHONPYCACHEPREFIX", os.path.join(tempfile.gettempdir(), "symform-bench-pycache"))
    return env


def run(out: Path, serial: bool = False, profile: Path | None = None) -> tuple[float, float]:
    env = _env()
    cmd = [sys.executable, "-c", SERIAL] if serial else [sys.executable, "-m", "symform.cli"]
    if profile is not None:
        cmd = [sys.executable, "-m", "cProfile", "-o", str(profile), "-m", "symform.cli"]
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
        prof = tmp / "report.prof"
        wp, _ = run(tmp / "profiled", profile=prof)
        breakdown = _breakdown(prof)
        out = {"warm_s": warm, "serial_s": ws, "cores": os.cpu_count(), "profiled_s": wp, "breakdown": breakdown}
    best = min(warm)
    print(f"where a warm report's time goes (one run under cProfile, {wp:.1f} s with the profiler's overhead; "
          f"cumulative, so nested entries overlap):")
    for name, t in breakdown:
        print(f"  {t:6.1f} s  {name}")
    print(f"{'PASS' if best <= 15 else 'FAIL'}  symform report <= 15 s with a warm cache: {best:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


def _breakdown(prof: Path, top: int = 18) -> list:
    """The largest cumulative times of symform's functions (and the import of its modules)."""
    import pstats

    st = pstats.Stats(str(prof))
    rows = []
    for (file, line, fn), (_cc, _nc, _tt, ct, _callers) in st.stats.items():
        if "/symform/" in file and "/site-packages/" not in file and fn not in ("<module>",):
            rows.append((f"{file.split('/symform/', 1)[1]}:{fn}", ct))
        elif fn == "_find_and_load" and "importlib" in file:
            rows.append(("imports (all modules)", ct))
    rows.sort(key=lambda r: -r[1])
    return rows[:top]


if __name__ == "__main__":
    sys.exit(main())
