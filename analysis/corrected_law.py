"""The corrected law (SIDO+) as a user-defined law: proven, flown and generated; writes ``reports/corrected_law/``.

    python analysis/corrected_law.py [--quick] [--out DIR] [--horizon S] [--fault-horizon S]
                                     [--backend auto|native|vm] [--no-c]

SIDO+ is the paper's SIDO law with ``c (E~_theta + xi_theta)`` in place of ``c (E~_theta - xi_theta)``
(:data:`symform.law.SIDO_PLUS_LAW`, defined through :mod:`symform.lawdef` like any user's law).
This script: derives ``z' = A z + B w`` and ``V'`` for SIDO and SIDO+ and checks, exactly, that
the ``2 c E~_omega . xi_theta`` term of the paper's law is there and that SIDO+ cancels it;
certifies ``V' <= -alpha V + gamma`` for both at the paper's gains; simulates SIDO, SIDO+, IDO
and COM on the paper scenario and under every fault scenario of ``analysis/faults/``; flies the
generated C of SIDO+ against its CasADi reference. ``--quick``: 0.5 s runs in CasADi's VM, no C,
written to a temporary folder unless ``--out`` is given (the size the tests run).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
QUICK_HORIZON = 0.5            # s
PROTOCOLS = ("SIDO", "SIDO+", "IDO", "COM")


def cross_term_claims(sc):
    """Exact statements of V' for SIDO+ and SIDO (the paper's law), in D~ and Delta U."""
    import casadi as ca

    from symform.verify.claims import Claim
    from symform.verify.setting import DroneSetting

    out = []
    for name in ("SIDO+", "SIDO"):
        st = DroneSetting(sc.protocol(name).with_(omega_dot="exact"))
        v, e = st.v, st.e
        dot = lambda a, b: ca.dot(a, b)  # noqa: E731
        base = (-dot(e["e_theta"], v["k_theta"] * e["e_theta"]) - dot(e["e_omega"], v["k_omega"] * e["e_omega"])
                - dot(v["xi_theta"], v["p_theta"] * v["xi_theta"]) - dot(v["xi_omega"], v["p_omega"] * v["xi_omega"])
                - dot(e["e_omega"], v["dtilde"]) + dot(v["xi_omega"], e["g"] * v["delta_u"]))
        vdot = st.present(st.ddt(e["V"]))
        cross = 2 * e["c"] * dot(e["e_omega"], v["xi_theta"])
        mode = f"{name}/exact"
        tag = name.replace("+", "plus")            # claim names are CasADi function names
        out.append(Claim(f"Vdot_without_cross_term_{tag}", "V' = -K_theta|E~_theta|^2 - K_omega|E~_omega|^2 - "
                         "P_theta|xi_theta|^2 - P_omega|xi_omega|^2 - E~_omega.D~ + xi_omega.G dU", "identity",
                         vdot, st.present(base), st.space, mode=mode, paper=False))
        out.append(Claim(f"Vdot_with_2c_cross_term_{tag}", "the same + 2 c E~_omega.xi_theta", "identity",
                         vdot, st.present(base + cross), st.space, mode=mode, paper=False))
        rhs = -v["k_omega"] * e["e_omega"] - v["dtilde"] - e["c"] * e["e_theta"]
        out.append(Claim(f"E_omega_closed_loop_{tag}", "E~_omega' = -K_omega E~_omega - D~ - c E~_theta", "identity",
                         st.present(st.ddt(e["e_omega"])), st.present(rhs), st.space, mode=mode, paper=False))
    return out


def findings(st) -> list[str]:
    """Sentences comparing SIDO+ with SIDO from the measured numbers (nothing typed in)."""
    out = []
    d = st.derivation
    if "SIDO" in d and "SIDO+" in d:
        a, b = d["SIDO"]["certificate"], d["SIDO+"]["certificate"]
        out.append(f"Certificate: alpha_max = {a['alpha_max']:.6g} (SIDO) and {b['alpha_max']:.6g} (SIDO+) at the "
                   "paper's gains. SIDO's conditions include the pivot that couples P_theta, K_omega and c "
                   "(the 2 c E~_omega.xi_theta term); SIDO+'s conditions are the paper's own K_omega > 1/2, "
                   "P_omega > 1/2 (with K_theta, P_theta > 0), independent of the graph.")

    def cmp(runs, where):
        s, p = runs.get("SIDO", {}), runs.get("SIDO+", {})
        if "error" in s or "error" in p:
            out.append(f"{where}: " + "; ".join(f"{k} {v['error'].split('. The run')[0]}" for k, v in runs.items()
                                               if "error" in v)
                       + ("; " + ", ".join(k for k, v in runs.items() if "error" not in v) + " ran to the end"
                          if any("error" not in v for v in runs.values()) else ""))
            return
        if not s or not p:
            return
        rel = lambda k: 100 * (p[k] / s[k] - 1) if s[k] else 0.0  # noqa: E731
        better = p["tracking_error_rms"] < s["tracking_error_rms"]
        out.append(f"{where}: SIDO+ against SIDO, relative difference: tracking RMS {rel('tracking_error_rms'):+.2g} %, "
                   f"tracking max {rel('tracking_error_max'):+.2g} %, consistency max {rel('consistency_error_max'):+.2g} %, "
                   f"RMS torque {rel('torque_rms'):+.2g} %, peak |U| {rel('torque_peak_cmd'):+.2g} %, transient max "
                   f"{rel('transient_max'):+.2g} %, saturation {p['saturation_pct']:.3g} % vs {s['saturation_pct']:.3g} % "
                   + ("(SIDO+ lower)." if better else "(SIDO+ not lower)."))

    cmp(st.paper_runs, "Paper scenario")
    for name, runs in st.fault_runs.items():
        cmp(runs, f"Fault {name}")
    out.append("The corrected term changes the torque by 2 c xi_theta / g, and xi_theta is charged only while the "
               "torque saturates (through G Delta U): where saturation is brief, as here, SIDO+ and SIDO fly almost "
               "the same trajectories. What SIDO+ gains is the proof: V' has no cross term left, and its certificate "
               "holds on gains where the paper's law has none (tests/test_corrected_law.py).")
    return out


def recorded_command(argv: list[str], out: Path) -> str:
    """The command line to record in the report, with ``--out`` relative to the repository when inside it.

    A report written with ``--out /abs/checkout/reports/corrected_law`` records
    ``--out reports/corrected_law``, so it reads the same from any checkout; a folder outside the
    repository is kept as given.
    """
    repo = HERE.parent.resolve()
    try:
        shown = str(out.resolve().relative_to(repo))
    except ValueError:
        shown = str(out)
    words, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a == "--out" and i + 1 < len(argv):
            words += [a, shown]
            i += 2
            continue
        words.append("--out=" + shown if a.startswith("--out=") else a)
        i += 1
    return " ".join(["python analysis/corrected_law.py", *words])


def main(argv: list[str] | None = None) -> int:
    from symform import lawstudy, scenario
    from symform.report import faults as fault_report
    from symform.verify.claims import check

    p = argparse.ArgumentParser(prog="analysis/corrected_law.py", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"{QUICK_HORIZON:g} s runs in the VM, no C")
    p.add_argument("--out", help="output folder (default: reports/corrected_law, or a temporary folder with --quick)")
    p.add_argument("--horizon", type=float, help="horizon of the paper-scenario runs in s (default: the scenario's)")
    p.add_argument("--fault-horizon", type=float, help="horizon of the fault runs in s, fault times scaled "
                                                       "(default: the fault scenarios' own)")
    p.add_argument("--backend", choices=["auto", "native", "vm"], help="simulation backend (default: auto)")
    p.add_argument("--no-c", action="store_true", help="skip the generated-C check")
    p.add_argument("--points", type=int, default=1000, help="random points per claim (>= 1000)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors (no progress bar or lines)")
    args = p.parse_args(argv)
    from symform.progress import stage_printer

    say = stage_printer(args.quiet, desc="corrected_law")       # a bar on a terminal, lines in a log
    t0 = time.perf_counter()
    horizon = QUICK_HORIZON if args.quick else args.horizon
    fault_h = QUICK_HORIZON if args.quick else args.fault_horizon
    backend = args.backend or ("vm" if args.quick else None)
    out = Path(args.out) if args.out else (Path(tempfile.mkdtemp(prefix="symform-corrected-")) if args.quick
                                           else HERE.parent / "reports" / "corrected_law")
    sc = scenario.paper()
    if horizon:
        sc = sc.with_sim(horizon=horizon, window_start=None)
    sc = lawstudy.with_protocols(sc, PROTOCOLS)
    st = lawstudy.LawStudy(sc.name, list(PROTOCOLS))
    fault_files = sorted((HERE / "faults").glob("*.toml"))
    say.total = 3 + len(fault_files) + (not (args.quick or args.no_c))
    st.derivation = lawstudy.derivation_rows(sc, ["SIDO", "SIDO+"], progress=say)
    say.advance()
    say("checking the cross-term claims (exact and numeric)")
    st.claims = [check(c, n=args.points).to_dict() for c in cross_term_claims(sc)]
    say.advance()
    say(f"simulating {', '.join(PROTOCOLS)} on the paper scenario ({sc.sim.horizon:g} s)")
    st.paper_runs = lawstudy.simulate_laws(sc, PROTOCOLS, backend=backend)
    say.advance()
    for f in fault_files:
        fsc = scenario.load(f)
        if fault_h:
            fsc = fault_report.shrink(fsc, fault_h)
        fsc = lawstudy.with_protocols(fsc, PROTOCOLS)
        say(f"simulating under {f.stem} ({fsc.sim.horizon:g} s)")
        try:
            st.fault_runs[f.stem] = lawstudy.simulate_laws(fsc, PROTOCOLS, backend=backend)
        except Exception as exc:  # noqa: BLE001 - a fault run that fails is reported, the others go on
            st.fault_runs[f.stem] = {p_: {"error": f"{type(exc).__name__}: {exc}"} for p_ in PROTOCOLS}
        say.advance()
    if not (args.quick or args.no_c):
        from symform.codegen import cgen

        if cgen.compiler() is None:
            st.notes.append("generated C not checked: no C compiler on this machine")
        else:
            say("flying the generated C of SIDO+ against CasADi (1 s)")
            with tempfile.TemporaryDirectory() as tmp:
                st.c_checks.append(lawstudy.c_check(sc, "SIDO+", 1.0, tmp))
        say.advance()
    st.notes += findings(st)
    st.meta = {"command": recorded_command(sys.argv[1:] if argv is None else argv, out),
               "paper_horizon_s": sc.sim.horizon, "fault_horizon_s": fault_h or "each scenario's own",
               "backend": backend or "auto", "claim_points": args.points,
               "wall_time_s": round(time.perf_counter() - t0, 1)}
    files = lawstudy.write(st, out, "The corrected law SIDO+ beside the paper's protocols",
                           "SIDO+ = the paper's SIDO law with c (E~_theta + xi_theta) in place of c (E~_theta - "
                           "xi_theta), defined through symform's law API (symform.lawdef) like any user's law. "
                           "Generated by analysis/corrected_law.py.")
    say.close()
    say("wrote " + ", ".join(map(str, files)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
