"""The FMI 2.0 co-simulation FMU of the generated controller, imported by fmpy.

Tolerance: a co-simulation of the recorded example through the FMU runs the same C on the
same inputs (the FMI doubles are cast to the controller's real type, as ``main.c`` does), so
in double it equals the Python reference bit for bit, and in float it must stay within the
per-value tolerance derived for ``make check`` (``example_tolerance.txt``).
"""
from __future__ import annotations

import zipfile

import numpy as np
import pytest

from codegen_support import build, needs_cc
from symform.codegen import cgen, fmu
from symform.codegen.discrete import ControllerSpec

fmpy = pytest.importorskip("fmpy", reason="fmpy is not installed (pip install fmpy; it is in symform's test extras)")

AX = ("roll", "pitch", "yaw")
SPECS = {"double": ControllerSpec(), "float": ControllerSpec(precision="float")}


def _cosimulate(path, folder, period, m) -> np.ndarray:
    from fmpy.fmi2 import FMU2Slave

    md = fmpy.read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ctrl")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    rows = cgen.read_outputs(folder.file("example_input.txt").read_text())
    own = [f"{f}.{a}" for f in ("theta", "omega", "theta0", "dtheta0", "ddtheta0") for a in AX] + ["leader_weight"]
    got = []
    for k, r in enumerate(rows):
        s.setReal([vr[n] for n in own], list(r[:16]))
        for j in range(m):
            q = r[17 + 13 * j:17 + 13 * (j + 1)]
            n = f"nbr{j + 1}"
            s.setInteger([vr[f"{n}.valid"], vr[f"{n}.fault"], vr[f"{n}.tick"]], [int(q[0]), int(q[2]), int(q[3])])
            s.setReal([vr[f"{n}.weight"]] + [vr[f"{n}.{f}.{a}"] for f in ("theta", "omega", "accel") for a in AX],
                      [q[1]] + list(q[4:13]))
        s.doStep(currentCommunicationPoint=k * period, communicationStepSize=period)
        ints = s.getInteger([vr["msg.tick"], vr["fault"]])
        reals = s.getReal([vr[f"{f}.{a}"] for f in ("torque", "torque_cmd", "msg.theta", "msg.omega", "msg.accel")
                           for a in AX])
        got.append(list(ints) + list(reals))
    s.terminate()
    s.freeInstance()
    return np.array(got)


@needs_cc
@pytest.mark.parametrize("name", list(SPECS))
def test_fmu_validates_and_reproduces_the_recorded_example(tmp_path_factory, tmp_path, name):
    b = build(tmp_path_factory, SPECS[name])
    path = fmu.write_fmu(b.folder, tmp_path / "ctrl.fmu")
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    assert {"modelDescription.xml", "binaries/linux64/symform_ctrl_fmu.so", "sources/fmu.c",
            "sources/symform_ctrl_kernel.c"} <= names
    md = fmpy.read_model_description(str(path))
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["theta.roll"] == "rad" and units["nbr2.accel.yaw"] == "rad/s2" and units["torque.pitch"] == "N.m"
    assert {u.name for u in md.unitDefinitions} == {"rad", "rad/s", "rad/s2", "N.m"}
    got = _cosimulate(path, b.folder, b.spec.period, b.spec.max_in_degree)
    want = cgen.read_outputs(b.folder.file("example_output.txt").read_text())
    tol = cgen.read_outputs(b.folder.file("example_tolerance.txt").read_text())
    assert got.shape == want.shape == (100, 17)
    if name == "double":
        assert np.array_equal(got, want)
    else:
        assert np.all(np.abs(got - want) <= tol)


@needs_cc
def test_fmu_refuses_a_step_that_is_not_whole_periods(tmp_path_factory, tmp_path):
    from fmpy.fmi2 import FMU2Slave

    b = build(tmp_path_factory, SPECS["double"])
    path = fmu.write_fmu(b.folder, tmp_path / "ctrl.fmu")
    md = fmpy.read_model_description(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ctrl")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    with pytest.raises(Exception, match="fmi2Error|failed"):
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.5 * b.spec.period)
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=2 * b.spec.period)   # two whole periods
    assert s.getInteger([md.modelVariables[-1].valueReference])[0] == 4    # no slot, not pinned: NO_REFERENCE
    s.freeInstance()
