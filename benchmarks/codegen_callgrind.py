"""Instructions per controller step of the generated C, counted by callgrind (deterministic).

For each build (double / float, and the forward-Euler variant as a second point) this
generates the controller folder of drone 3 of the paper formation (two in-neighbours), builds
the example with the Makefile's flags, replays a recorded closed-loop input sequence under
``valgrind --tool=callgrind --toggle-collect=<prefix>_step`` (only the step, inclusive), and
prints instructions per step beside code size and stack. The baseline measured in the same
run is the CasADi kernel alone (``--toggle-collect=<prefix>_kernel``): their ratio is the
cost of the C API's checks and copies.

    python benchmarks/codegen_callgrind.py [--steps 200] [--keep DIR]
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

VARIANTS = {
    "double": {"precision": "double"},
    "float": {"precision": "float"},
    "double-euler": {"precision": "double", "euler": True},
}


def callgrind_instructions(exe: Path, args: list, function: str, workdir: Path) -> int:
    """Instructions executed inside ``function`` (inclusive) over the run."""
    out = workdir / f"callgrind.{function}.out"
    cmd = ["valgrind", "--tool=callgrind", f"--toggle-collect={function}", f"--callgrind-out-file={out}",
           str(exe), *args]
    r = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"valgrind failed:\n{r.stderr[-2000:]}")
    text = out.read_text()
    m = re.search(r"^(?:summary|totals):\s*(\d+)", text, re.M)
    if not m:
        raise RuntimeError(f"no instruction total in {out}")
    return int(m.group(1))


def measure(name: str, options: dict, steps: int, root: Path) -> dict:
    from symform import scenario
    from symform.codegen import cgen, discrete, sil

    sc = scenario.paper()
    changes = {"precision": options["precision"]}
    if options.get("euler"):
        changes["discretisation"] = discrete.Discretisation(aux="euler", differentiator="euler")
    drone = 3
    run = sil.run(sc, "SIDO", horizon=steps * 1e-3, backend="python", record=drone, spec_changes=changes)
    spec = discrete.spec_from_scenario(sc, "SIDO", drone, **changes)
    folder = cgen.generate(spec, root / name, recording=run.recording)
    cc = cgen.compiler()
    subprocess.run(["make", "-s", f"CC={cc}", "example"], cwd=folder.path, check=True, capture_output=True)
    exe = folder.path / "example"
    args = ["example_input.txt"]
    step_ir = callgrind_instructions(exe, args, f"{spec.prefix}_step", folder.path)
    kernel_ir = callgrind_instructions(exe, args, f"{spec.prefix}_kernel", folder.path)
    mem = cgen.memory_report(folder, root / f"{name}-mem")
    return {"name": name, "steps": steps, "step": step_ir / steps, "kernel": kernel_ir / steps,
            "text": mem.text, "data": mem.data, "bss": mem.bss, "stack": mem.stack[f"{spec.prefix}_step"],
            "state": cgen.struct_sizes(discrete.DiscreteController(spec))["state"]}


def main(argv: list | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="recorded steps replayed (default 200)")
    ap.add_argument("--keep", help="keep the generated folders here (default: a temporary folder)")
    ap.add_argument("--variants", nargs="*", choices=list(VARIANTS), default=list(VARIANTS))
    args = ap.parse_args(argv)
    if args.steps < 1:
        ap.error(f"--steps: expected a positive integer, received {args.steps}")
    for tool in ("valgrind", "make"):
        if shutil.which(tool) is None:
            print(f"skipped: {tool} not found", file=sys.stderr)
            return 0
    from symform.codegen import cgen

    if cgen.compiler() is None:
        print("skipped: no C compiler", file=sys.stderr)
        return 0
    tmp = None
    if args.keep:
        root = Path(args.keep)
        root.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="symform_bench_")
        root = Path(tmp.name)
    try:
        rows = [measure(name, VARIANTS[name], args.steps, root) for name in args.variants]
    finally:
        if tmp is not None:
            tmp.cleanup()
    print(f"callgrind, {args.steps} recorded closed-loop steps of drone 3 (paper formation, SIDO, 1 kHz), "
          f"-O2 -ffp-contract=off")
    print(f"{'build':14s} {'instr/step':>11s} {'kernel':>9s} {'step/kernel':>11s} {'code B':>8s} "
          f"{'data+bss B':>10s} {'stack B':>8s} {'state B':>8s}")
    for r in rows:
        print(f"{r['name']:14s} {r['step']:11.0f} {r['kernel']:9.0f} {r['step'] / r['kernel']:11.3f} "
              f"{r['text']:8d} {r['data'] + r['bss']:10d} {r['stack']:8d} {r['state']:8d}")
    print("instructions per step: " + ", ".join(f"{r['name']} {r['step']:.0f}" for r in rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
