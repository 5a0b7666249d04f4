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
