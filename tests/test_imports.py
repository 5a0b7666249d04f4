"""Import only what a command needs: simulating does not import SymPy, the verification package,
matplotlib or the report (issue 11: 2.1 s of a 15.8 s `symform simulate` was imports)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

PROBE = """
import json, sys
from symform.cli import main
status = main(sys.argv[1:])
print(json.dumps({"status": status, "modules": sorted(sys.modules)}))
"""

NEVER_TO_SIMULATE = ("sympy", "symform.verify", "symform.report", "symform.codegen", "matplotlib", "control",
                     "dask", "xarray", "pandas")


def _modules(args, tmp_path):
    env = dict(os.environ, SYMFORM_CACHE=os.environ.get("SYMFORM_CACHE", str(tmp_path / "cache")))
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, cwd=tmp_path,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["status"] == 0, proc.stderr
    return set(out["modules"])


def _imported(modules, name):
    return any(m == name or m.startswith(name + ".") for m in modules)


@pytest.fixture
def tiny(tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('name = "tiny"\nprotocols = ["COM"]\n[simulation]\nhorizon = 0.01\n')
    return cfg


def test_symform_simulate_imports_neither_sympy_nor_the_verification_package(tmp_path, tiny):
    mods = _modules(["simulate", "--config", str(tiny), "--out", str(tmp_path / "out"), "--quiet"], tmp_path)
    assert "symform.simulate" in mods and "casadi" in mods        # the probe saw the run's imports
    assert [m for m in NEVER_TO_SIMULATE if _imported(mods, m)] == []


def test_symform_sweep_imports_no_sympy(tmp_path, tiny):
    sw = tmp_path / "s.toml"
    sw.write_text(f'[sweep]\nscenario = "{tiny.name}"\n[[axis]]\nfield = "initial.theta[1][1]"\nvalues = [0.0, 0.01]\n')
    mods = _modules(["sweep", str(sw), "--out", str(tmp_path / "sw"), "--executor", "serial", "--quiet",
                     "--no-figures"], tmp_path)
    assert "symform.sweep" in mods
    assert [m for m in ("sympy", "symform.verify", "symform.report", "dask") if _imported(mods, m)] == []


RENDER_FROM_CACHE = """
import importlib, json, sys
from symform import cache
from symform.cli import main                                  # what `symform report` imports first
from symform.report import audit_md, paper, stages            # the report and its cached steps
for name in sorted(cache.TYPES):                              # every module a cached result is built from
    importlib.import_module(name.partition(":")[0])
value, prov = cache.cached("audit", {"probe": 1}, lambda: sys.exit("the audit was not in the results cache"))
print(json.dumps({"hit": prov.hit, "section": audit_md.section(value), "summary": paper._audit_summary(value),
                  "modules": sorted(sys.modules)}))
"""


def _verdict(name, mode, exact, numeric, **kw):
    from symform.verify.claims import Verdict

    return Verdict(name=name, reference="ref", kind="identity", mode=mode, exact=exact, numeric=numeric,
                   residual="" if exact == "holds" else "2*c*xi", residual_latex="", max_residual=0.25,
                   points=1000, counterexample=None, agree=True, **kw)


def test_a_report_rendered_from_the_results_cache_imports_no_sympy(tmp_path, monkeypatch):
    """The warm `symform report` path: a derivation audit read back from the results cache and rendered.

    The audit is stored here, in this process (which has SymPy); a fresh interpreter reads it back
    through the cache, renders the audit section and summary, and must not have imported SymPy
    (issue: ~1 s of a 1.7 s warm report was importing SymPy through ``symform.verify``)."""
    from symform import cache
    from symform.report import audit_md, auditdata
    from symform.report import paper as report

    monkeypatch.setenv("SYMFORM_RESULTS_CACHE", str(tmp_path / "results"))
    monkeypatch.delenv(cache.ENV_OFF, raising=False)
    fixed = _verdict("Vdot_alpha_gamma", "SIDO/exact", "holds", "holds")
    data = auditdata.AuditData("paper", [
        _verdict("Vdot_alpha_gamma", "SIDO/exact", "undecided", "fails", required=True, corrected=fixed),
        _verdict("lemma4", "graph", "holds", "holds")],
        auditdata.CertificateData("172/125", 1.376, 1.4, 0.5, True, "gamma words"))
    value, prov = cache.cached("audit", {"probe": 1}, lambda: data)
    assert not prov.hit                                          # stored now, for the subprocess to read
    env = dict(os.environ, SYMFORM_RESULTS_CACHE=str(tmp_path / "results"))
    proc = subprocess.run([sys.executable, "-c", RENDER_FROM_CACHE], capture_output=True, text=True, cwd=tmp_path,
                          env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["hit"]                                           # read back, not recomputed
    assert out["section"] == audit_md.section(data) and out["summary"] == report._audit_summary(data)
    mods = set(out["modules"])
    assert "symform.verify.claims" in mods and "symform.report.auditdata" in mods   # the probe decoded Verdicts
    assert [m for m in ("sympy", "symform.bridge", "symform.verify.audit", "symform.verify.lyapunov")
            if _imported(mods, m)] == []
