"""The ``symform`` command: a thin layer over the public API.

    symform report [--scenario paper|FILE.toml] [--out DIR]
    symform simulate --config FILE.toml [--protocol NAME ...] [--omega-dot MODE] [--out DIR] [--csv]
    symform scenario show paper|FILE.toml
    symform scenario list

Errors in the user's input print one clear message and exit with status 2; nothing already
written is removed. A run that diverges or leaves its envelope (``[simulation] envelope``)
prints why, keeps what it computed (``..._partial.npz/json``) and the command exits with
status 1. A file that cannot be written (disk full, no permission, read-only file system)
prints the file, the bytes it needed and the bytes free, the files saved before and the runs
not saved, and exits with status 1. Ctrl-C exits with status 130 and lists the files of the runs that had finished:
each run is saved as soon as it finishes, and every file is written atomically.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
import warnings
from pathlib import Path

from .errors import StabilityWarning, SymformError
from .fileio import OutputError, as_output_error, make_dir, write_text
from .options import OMEGA_DOT

__all__ = ["main"]


def _say(msg: str) -> None:
    print(msg, flush=True)


def _file_stem(text: str) -> str:
    """``text`` as a file-name stem: no dots (``Path.with_suffix`` would cut at them), no separators."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_") or "scenario"


def _cmd_report(args) -> int:
    from . import scenario as scn
    from .report import paper as report

    sc = scn.load(args.scenario)
    out = Path(args.out) if args.out else Path("reports") / _file_stem(sc.name)
    from .progress import stage_printer

    report.build(sc, out, progress=stage_printer(args.quiet), realisable=not args.no_realisable,
                 step_check_runs=not args.no_step_check)
    return 0


def _cmd_simulate(args) -> int:
    from . import scenario as scn
    from .study import RunsInterrupted, run_protocols

    sc = scn.load(args.config)
    names = args.protocol or [c.name for c in sc.protocols]
    for name in names:
        sc.protocol(name)  # validates the name before anything runs
    out = make_dir(args.out)
    if not args.quiet:
        _say(f"simulating scenario {sc.name!r}: {', '.join(names)} ({sc.sim.steps} steps each)")
    kept: list[str] = []                   # files of the runs saved completely
    written: list[str] = []                # every file written completely (a disk may fill mid-run)
    saved_runs: list[str] = []
    failed: list[str] = []

    def stem_of(name: str, mode: str) -> Path:
        return out / _file_stem(f"{sc.name}_{name}_{mode}")

    from . import traceio
    from .progress import stage_printer

    say = stage_printer(args.quiet)

    def save(run) -> None:                 # each run as soon as it finishes (Ctrl-C keeps them)
        stem = stem_of(run.protocol, run.omega_dot)
        files = [str(p) for p in traceio.save(run.result, stem, args.format)]
        written.extend(files)
        if args.csv and args.format != "csv":
            files.append(str(run.result.to_csv(stem.with_name(stem.name + ".csv"))))
            written.append(files[-1])
        mpath = stem.with_name(stem.name + "_metrics.json")
        write_text(mpath, json.dumps(run.metrics.to_dict(), indent=1) + "\n")
        files.append(str(mpath))
        kept.extend(files)
        saved_runs.append(run.protocol)
        say(f"  wrote {', '.join(files)}")

    def failure(name: str, exc) -> None:   # a diverged run: say why, keep what it computed
        failed.append(name)
        print(f"symform simulate: error: {name}: {exc}", file=sys.stderr, flush=True)
        if getattr(exc, "result", None) is not None:
            mode = exc.result.meta.get("law", {}).get("omega_dot", args.omega_dot or sc.law.omega_dot)
            stem = stem_of(name, mode)
            npz, js = exc.result.save(stem.with_name(stem.name + "_partial"))
            kept.extend([str(npz), str(js)])
            _say(f"  wrote what {name} computed before it stopped: {npz}, {js}")

    try:
        run_protocols(sc, omega_dot=args.omega_dot, protocols=names, progress=say, on_done=save, on_error=failure)
    except RunsInterrupted as exc:
        exc.kept = list(kept)
        raise
    except OutputError as exc:             # disk full, read-only...: say what was saved and what was not
        exc.saved = list(dict.fromkeys(kept + written))
        exc.not_saved = [n for n in names if n not in saved_runs and n not in failed]
        raise
    return 1 if failed else 0


def _cmd_scenario(args) -> int:
    from . import scenario as scn

    if args.action == "list":
        for name, make in scn.BUILTIN.items():
            _say(f"{name}: {make().description}")
        return 0
    if not args.name:
        raise SymformError("scenario show: expected a built-in name (" + ", ".join(scn.BUILTIN)
                           + ") or a TOML file, received nothing")
    sys.stdout.write(scn.load(args.name).to_toml())
    return 0


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="symform", description="Distributed attitude control of quadrotor "
                                "formations: simulate, verify and report, built symbolically once.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("report", help="run the paper comparison and write reports/<scenario>/")
    r.add_argument("--scenario", default="paper", help="built-in name or TOML file (default: paper)")
    r.add_argument("--out", help="output directory (default: reports/<scenario name>)")
    r.add_argument("--no-realisable", action="store_true", help="skip the 'estimated' Omega_id' runs")
    r.add_argument("--no-step-check", action="store_true", help="skip the dt/2 runs")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    r.set_defaults(func=_cmd_report)

    s = sub.add_parser("simulate", help="simulate a scenario and save the traces")
    s.add_argument("--config", required=True, help="scenario TOML file (or a built-in name)")
    s.add_argument("--protocol", action="append", help="protocol to run (repeatable; default: all)")
    s.add_argument("--omega-dot", choices=OMEGA_DOT.choices, help="override the Omega_id' mode")
    s.add_argument("--out", default="out", help="output directory (default: out)")
    s.add_argument("--csv", action="store_true", help="also write CSV")
    s.add_argument("--format", choices=["npz", "mat", "nc", "csv"], default="npz",
                   help="trace format (default npz, uncompressed; mat: MATLAB; nc: netCDF; symform.traceio)")
    s.add_argument("--quiet", action="store_true", help="print nothing but errors")
    s.set_defaults(func=_cmd_simulate)

    c = sub.add_parser("scenario", help="show or list scenarios")
    c.add_argument("action", choices=["show", "list"])
    c.add_argument("name", nargs="?", help="built-in name or TOML file")
    c.set_defaults(func=_cmd_scenario)

    # subcommands that live with their subsystem (verify, codegen): each module has register(sub)
    # ``command`` (the one being run): import only the extensions needed to parse it, so that
    # `symform simulate` does not import SymPy through symform.verify (issue 11)
    import importlib

    for mod in EXTENSIONS if command not in sub.choices else ():
        try:
            module = importlib.import_module(mod)
        except ImportError as exc:
            if exc.name is None or not (mod + ".").startswith(exc.name + "."):
                raise                    # a broken module must not hide behind a missing one
            continue
        module.register(sub)
        if command is not None and command in sub.choices:
            break
    return p


#: Modules that add a subcommand through ``register(subparsers)``.
EXTENSIONS = ("symform.sweep_cli", "symform.verify.cli", "symform.codegen.cli", "symform.gains_cli")


def main(argv: list[str] | None = None) -> int:
    """Run the ``symform`` command; returns the exit status (0; 1 when a run diverged or left its envelope
    or a file could not be written;
    2 for bad input; 130 when interrupted).

    Parameters
    ----------
    argv : list of str, optional
        The arguments after ``symform`` (default: ``sys.argv[1:]``).

    Returns
    -------
    int
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(next((a for a in argv if not a.startswith("-")), None))
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning(args.command, warnings.showwarning)
        return _run(args, t0)


def _show_warning(command: str, default):
    """A ``warnings.showwarning`` printing symform's own warnings as one line, without a source line."""
    from .faults import UnreachableWarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, (StabilityWarning, UnreachableWarning)) or category.__module__.startswith("symform"):
            print(f"symform {command}: warning: {message}", file=sys.stderr, flush=True)
        else:
            default(message, category, filename, lineno, file, line)
    return show


def _run(args, t0: float) -> int:
    try:
        return int(args.func(args) or 0)
    except SymformError as exc:
        print(f"symform {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        failed = as_output_error(exc)      # the machine: disk full, no permission, read-only -> 1
        if failed is None:                 # e.g. --out names an existing file: bad input -> 2
            print(f"symform {args.command}: error: {exc}", file=sys.stderr)
            return 2
        print(f"symform {args.command}: error: {failed}", file=sys.stderr)
        for path in failed.saved:
            print(f"symform {args.command}: saved {path}", file=sys.stderr)
        if failed.not_saved:
            print(f"symform {args.command}: not saved: {', '.join(failed.not_saved)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        kept = list(getattr(exc, "kept", []) or [])
        finished = list(getattr(exc, "finished", {}) or {})
        print(f"symform {args.command}: interrupted after {time.perf_counter() - t0:.0f} s; "
              "files written before the interruption are complete and kept (every file is written to a "
              "temporary name and renamed into place)", file=sys.stderr)
        if finished:
            print(f"symform {args.command}: runs that finished: {', '.join(finished)}", file=sys.stderr)
        for path in kept:
            print(f"symform {args.command}: kept {path}", file=sys.stderr)
        if not kept:
            print(f"symform {args.command}: no file was written by this command", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
