"""An FMI 2.0 co-simulation FMU of the generated controller (``symform codegen --fmu``).

The FMU wraps the same C (``<prefix>.c``, ``<prefix>_kernel.c``) behind the FMI 2.0 C API
(``sources/fmu.c``, written here against the FMI 2.0 standard's function signatures and
types, with no header of its own needed) and ships it compiled for ``binaries/linux64``.
``modelDescription.xml`` names every input and output with its unit (rad, rad/s, rad/s2,
N.m) and description; neighbour slots are ``nbr<k>.*`` (k = 1..M).

Timing: the controller is a sampled system of period T. ``fmi2DoStep(t, h)`` requires ``h``
to be a whole number of periods and runs one controller step per period from the inputs set
before the call (``dt = T``): the outputs after ``fmi2DoStep(t, T)`` are those of the sample
at ``t`` -- the torque to hold over the next period, as a flight task applies it. Inputs
change only between calls, so an ``h`` of several periods holds them (zero-order hold).
"""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

from ..errors import SymformError
from ..fileio import write_text
from .cgen import CodegenError, GeneratedFolder, compiler

__all__ = ["Variable", "variables", "write_fmu"]

_AXES = ("roll", "pitch", "yaw")
_UNITS = {"rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "rad/s2": {"rad": 1, "s": -2},
          "N.m": {"kg": 1, "m": 2, "s": -2}}


@dataclass(frozen=True)
class Variable:
    """One FMI variable: name, value reference, causality, type, unit, description, C lvalue."""

    name: str
    vr: int
    causality: str
    type: str
    unit: str
    description: str
    lvalue: str


def variables(m: int) -> list:
    """The FMU's variables for ``m`` neighbour slots (inputs first, then outputs)."""
    out = []

    def add(name, causality, typ, unit, desc, lvalue):
        out.append(Variable(name, len(out) + 1, causality, typ, unit, desc, lvalue))

    def vec(prefix, causality, unit, desc, lv):
        for i, ax in enumerate(_AXES):
            add(f"{prefix}.{ax}", causality, "Real", unit, f"{desc} ({ax})", f"{lv}[{i}]")

    vec("theta", "input", "rad", "measured attitude", "s->in.theta")
    vec("omega", "input", "rad/s", "measured attitude rates", "s->in.omega")
    vec("theta0", "input", "rad", "leader attitude (read when leader_weight > 0)", "s->in.theta0")
    vec("dtheta0", "input", "rad/s", "leader attitude rates", "s->in.dtheta0")
    vec("ddtheta0", "input", "rad/s2", "leader attitude accelerations", "s->in.ddtheta0")
    add("leader_weight", "input", "Real", "", "pinning weight b_i0 >= 0 (0: not pinned)", "s->in.leader_weight")
    for k in range(m):
        n, lv = f"nbr{k + 1}", f"s->in.nbr[{k}]"
        add(f"{n}.valid", "input", "Integer", "", f"slot {k + 1}: nonzero when its message is fresh", f"{lv}.valid")
        add(f"{n}.weight", "input", "Real", "", f"slot {k + 1}: a_ij >= 0", f"{lv}.weight")
        add(f"{n}.fault", "input", "Integer", "", f"slot {k + 1}: the sender's fault bits", f"{lv}.msg.fault")
        add(f"{n}.tick", "input", "Integer", "", f"slot {k + 1}: the sender's sample counter", f"{lv}.msg.tick")
        vec(f"{n}.theta", "input", "rad", f"slot {k + 1}: sender's attitude", f"{lv}.msg.theta")
        vec(f"{n}.omega", "input", "rad/s", f"slot {k + 1}: sender's rates", f"{lv}.msg.omega")
        vec(f"{n}.accel", "input", "rad/s2", f"slot {k + 1}: sender's acceleration", f"{lv}.msg.accel")
    vec("torque", "output", "N.m", "applied torque sat(U), within the bounds", "s->out.torque")
    vec("torque_cmd", "output", "N.m", "commanded torque U before saturation", "s->out.torque_cmd")
    vec("msg.theta", "output", "rad", "message to transmit: attitude", "s->out.msg.theta")
    vec("msg.omega", "output", "rad/s", "message to transmit: rates", "s->out.msg.omega")
    vec("msg.accel", "output", "rad/s2", "message to transmit: acceleration over the next period", "s->out.msg.accel")
    add("msg.tick", "output", "Integer", "", "sample counter of the message", "s->out.msg.tick")
    add("fault", "output", "Integer", "", "fault bits of the last step (0 = healthy)", "s->out.fault")
    return out


def _guid(folder: GeneratedFolder) -> str:
    h = hashlib.sha256()
    for f in folder.sources + (folder.file("{p}.h"), folder.file("{p}_kernel.h")):
        h.update(Path(f).read_bytes())
    d = h.hexdigest()
    return "{" + f"{d[:8]}-{d[8:12]}-{d[12:16]}-{d[16:20]}-{d[20:32]}" + "}"


def _model_description(folder: GeneratedFolder, ident: str, vs: list) -> str:
    spec = folder.spec
    units = "\n".join(f'    <Unit name="{escape(u)}"><BaseUnit ' + " ".join(f'{k}="{v}"' for k, v in b.items())
                      + "/></Unit>" for u, b in _UNITS.items())
    rows = []
    for v in vs:
        attrs = f'name="{escape(v.name)}" valueReference="{v.vr}" causality="{v.causality}" ' \
                f'variability="discrete" description="{escape(v.description)}"'
        if v.causality == "output":
            attrs += ' initial="exact"'
        if v.type == "Real":
            body = '<Real start="0.0"' + (f' unit="{v.unit}"' if v.unit else "") + "/>"
        else:
            body = '<Integer start="0"/>'
        rows.append(f"    <ScalarVariable {attrs}>{body}</ScalarVariable>")
    outputs = "\n".join(f'      <Unknown index="{i + 1}"/>' for i, v in enumerate(vs) if v.causality == "output")
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{ident}" guid="{_guid(folder)}"
  description="symform discrete attitude controller of one follower ({escape(spec.law.name)}, {spec.precision}, period {spec.period:g} s)"
  generationTool="symform" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{ident}" canHandleVariableCommunicationStepSize="true"
    canNotUseMemoryManagementFunctions="true" canBeInstantiatedOnlyOncePerProcess="false"/>
  <UnitDefinitions>
{units}
  </UnitDefinitions>
  <DefaultExperiment startTime="0.0" stepSize="{spec.period!r}"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{outputs}
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


_FMU_C = r"""/* fmu.c -- FMI 2.0 co-simulation wrapper of @P@ (generated by symform; see modelDescription.xml).
 * Types and signatures follow the FMI 2.0 standard; no FMI header is needed to build it. */
#include <stddef.h>
#include <string.h>
#include "@P@.h"

#if defined(_WIN32)
#define SF_EXPORT __declspec(dllexport)
#else
#define SF_EXPORT __attribute__((visibility("default")))
#endif

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef struct {
    @P@_state state;
    @P@_input in;
    @P@_output out;
    double time;
    void (*freeMemory)(void *);
} sf_instance;

#define SF_GUID "@GUID@"
#define SF_PERIOD @PERIOD@

SF_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
SF_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }
SF_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])
{ (void)c; (void)on; (void)n; (void)cat; return fmi2OK; }

SF_EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                                        const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    sf_instance *s;
    (void)name; (void)location; (void)visible; (void)logging;
    if (type != fmi2CoSimulation || guid == NULL || strcmp(guid, SF_GUID) != 0 || cb == NULL
        || cb->allocateMemory == NULL || cb->freeMemory == NULL) return NULL;
    s = (sf_instance *)cb->allocateMemory(1, sizeof(sf_instance));
    if (s == NULL) return NULL;
    memset(s, 0, sizeof(*s));
    s->freeMemory = cb->freeMemory;
    @P@_init(&s->state);
    s->in.dt = (@P@_real)SF_PERIOD;
    return s;
}

SF_EXPORT void fmi2FreeInstance(fmi2Component c) { if (c) ((sf_instance *)c)->freeMemory(c); }
SF_EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real start,
                                         fmi2Boolean stop_defined, fmi2Real stop)
{ (void)tol_defined; (void)tol; (void)stop_defined; (void)stop; if (!c) return fmi2Error;
  ((sf_instance *)c)->time = start; return fmi2OK; }
SF_EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
SF_EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
SF_EXPORT fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }
SF_EXPORT fmi2Status fmi2Reset(fmi2Component c)
{ sf_instance *s = (sf_instance *)c; if (!s) return fmi2Error; @P@_init(&s->state);
  memset(&s->in, 0, sizeof(s->in)); memset(&s->out, 0, sizeof(s->out)); s->in.dt = (@P@_real)SF_PERIOD;
  return fmi2OK; }

SF_EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    sf_instance *s = (sf_instance *)c;
    size_t i;
    if (!s) return fmi2Error;
    for (i = 0; i < n; ++i) {
        switch (vr[i]) {
@GET_REAL@
        default: return fmi2Error;
        }
    }
    return fmi2OK;
}

SF_EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    sf_instance *s = (sf_instance *)c;
    size_t i;
    if (!s) return fmi2Error;
    for (i = 0; i < n; ++i) {
        switch (vr[i]) {
@SET_REAL@
        default: return fmi2Error;
        }
    }
    return fmi2OK;
}

SF_EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
{
    sf_instance *s = (sf_instance *)c;
    size_t i;
    if (!s) return fmi2Error;
    for (i = 0; i < n; ++i) {
        switch (vr[i]) {
@GET_INT@
        default: return fmi2Error;
        }
    }
    return fmi2OK;
}

SF_EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[])
{
    sf_instance *s = (sf_instance *)c;
    size_t i;
    if (!s) return fmi2Error;
    for (i = 0; i < n; ++i) {
        switch (vr[i]) {
@SET_INT@
        default: return fmi2Error;
        }
    }
    return fmi2OK;
}

SF_EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
SF_EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
SF_EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
SF_EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }

SF_EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c; (void)st; return fmi2Error; }
SF_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) { (void)c; (void)st; return fmi2Error; }
SF_EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c; (void)st; return fmi2Error; }
SF_EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *n)
{ (void)c; (void)st; (void)n; return fmi2Error; }
SF_EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n)
{ (void)c; (void)st; (void)b; (void)n; return fmi2Error; }
SF_EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *st)
{ (void)c; (void)b; (void)n; (void)st; return fmi2Error; }
SF_EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                                  const fmi2ValueReference z[], size_t nz, const fmi2Real du[],
                                                  fmi2Real dz[])
{ (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz; return fmi2Error; }
SF_EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                 const fmi2Integer order[], const fmi2Real v[])
{ (void)c; (void)vr; (void)n; (void)order; (void)v; return fmi2Error; }
SF_EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                  const fmi2Integer order[], fmi2Real v[])
{ (void)c; (void)vr; (void)n; (void)order; (void)v; return fmi2Error; }

SF_EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior)
{
    sf_instance *s = (sf_instance *)c;
    double q;
    long k, periods;
    (void)no_prior;
    if (!s || !(h > 0.0)) return fmi2Error;
    q = h / SF_PERIOD;
    periods = (long)(q + 0.5);
    if (periods < 1 || (q - (double)periods) > 1e-6 || ((double)periods - q) > 1e-6) return fmi2Error;
    for (k = 0; k < periods; ++k) {
        s->in.dt = (@P@_real)SF_PERIOD;
        @P@_step(&s->state, &s->in, &s->out);
    }
    s->time = t + h;
    return fmi2OK;
}

SF_EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
SF_EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v)
{ (void)c; (void)k; (void)v; return fmi2Discard; }
SF_EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{ sf_instance *s = (sf_instance *)c; if (!s || k != fmi2LastSuccessfulTime) return fmi2Discard; *v = s->time;
  return fmi2OK; }
SF_EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
{ (void)c; (void)k; (void)v; return fmi2Discard; }
SF_EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
{ (void)c; (void)k; (void)v; return fmi2Discard; }
SF_EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v)
{ (void)c; (void)k; (void)v; return fmi2Discard; }
"""


def _switches(vs: list, real: str) -> dict:
    def case(v, body):
        return f"        case {v.vr}u: {body} break;"
    reals = [v for v in vs if v.type == "Real"]
    ints = [v for v in vs if v.type == "Integer"]
    return {
        "GET_REAL": "\n".join(case(v, f"v[i] = (fmi2Real){v.lvalue};") for v in reals),
        "SET_REAL": "\n".join(case(v, f"{v.lvalue} = ({real})v[i];") for v in reals if v.causality == "input"),
        "GET_INT": "\n".join(case(v, f"v[i] = (fmi2Integer){v.lvalue};") for v in ints),
        "SET_INT": "\n".join(case(v, f"{v.lvalue} = ({'int32_t' if v.name.endswith('valid') else 'uint32_t'})v[i];")
                             for v in ints if v.causality == "input"),
    }


def write_fmu(folder: GeneratedFolder, path: str | Path | None = None, *, cc: str | None = None) -> Path:
    """Write ``<prefix>.fmu`` (default: in the folder) and return its path (module docstring).

    Raises
    ------
    CodegenError
        When no C compiler exists or the build fails (with the compiler's output).
    """
    cc = cc or compiler()
    if cc is None:
        raise CodegenError("--fmu: no C compiler found (set $CC, or install gcc)")
    spec = folder.spec
    p = spec.prefix
    ident = f"{p}_fmu"
    vs = variables(spec.max_in_degree)
    guid = _guid(folder)
    c = _FMU_C.replace("@P@", p).replace("@GUID@", guid).replace("@PERIOD@", repr(spec.period))
    for k, v in _switches(vs, f"{p}_real").items():
        c = c.replace(f"@{k}@", v)
    work = folder.path / "fmu_build"
    if work.exists():
        shutil.rmtree(work)
    (work / "sources").mkdir(parents=True)
    (work / "binaries" / "linux64").mkdir(parents=True)
    write_text(work / "sources" / "fmu.c", c)
    for name in (f"{p}.h", f"{p}.c", f"{p}_kernel.h", f"{p}_kernel.c"):
        shutil.copy(folder.path / name, work / "sources" / name)
    write_text(work / "modelDescription.xml", _model_description(folder, ident, vs))
    src = work / "sources"
    cmd = [cc, "-std=c99", "-O2", "-ffp-contract=off", "-fno-math-errno", "-Wall", "-Wextra", "-Werror", "-fPIC",
           "-shared", "-fvisibility=hidden", "-I", str(src), "-o", str(work / "binaries" / "linux64" / f"{ident}.so"),
           str(src / "fmu.c"), str(src / f"{p}.c"), str(src / f"{p}_kernel.c"), "-lm"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise CodegenError(f"building the FMU failed:\n{r.stdout}{r.stderr}")
    out = Path(path) if path is not None else folder.path / f"{p}.fmu"
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(work.rglob("*")):
            if f.is_file():
                info = zipfile.ZipInfo(str(f.relative_to(work)), date_time=(2020, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                z.writestr(info, f.read_bytes())
    tmp.replace(out)                                   # atomic: never a half-written FMU
    shutil.rmtree(work)
    if not out.exists():  # pragma: no cover
        raise SymformError(f"the FMU {out} was not written")
    return out
