"""The generated controller on an emulated Arm core: cross-compiled, linked freestanding, run.

:func:`build_image` compiles a generated folder with ``arm-none-eabi-gcc`` (Debian's
``gcc-arm-none-eabi`` + ``libnewlib-arm-none-eabi``) for one of :data:`CORES`, links it with
a minimal harness (its own vector table, no C runtime start-up, its own linker script: the
controller has no ``.data``/``.bss`` to initialise) and newlib's libm, and :class:`Machine`
runs it in the ``unicorn`` emulator (PyPI): the caller writes the input struct into the
harness's RAM, calls ``<prefix>_step`` and reads the outputs back, as a flight task would.
Each call counts the instructions executed (from the harness's entry to its return: the
step plus a handful of call instructions) and the stack used (the stack is painted before
each call and the lowest overwritten word found after it).

Cores (:data:`CORES`): ``cortex-m4`` (FPv4-SP-D16, Unicorn's Cortex-M4 model) and
``cortex-m7`` (FPv5-D16). Unicorn's Cortex-M7 model rejects double-precision VFP
instructions (TRAPS.md), so M7 code runs on Unicorn's ARMv8 "max" model in Thumb state:
the same Thumb-2 and VFP instructions, counted the same way.
"""
from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SymformError
from ..fileio import write_text
from .cgen import CodegenError, GeneratedFolder, _ctypes_types
from .discrete import ControllerInput, ControllerState, Message, StepOutput

__all__ = ["CORES", "Core", "toolchain", "unicorn_available", "missing", "build_image", "Image", "Machine",
           "StepCount"]

FLASH, RAM, RAM_SIZE, STACK = 0x08000000, 0x20000000, 0x40000, 0x8000
_STOP = 0x08000000 + 0x100            # the harness's halt loop: the link register of every call


@dataclass(frozen=True)
class Core:
    name: str
    flags: tuple
    unicorn_cpu: str
    note: str


CORES = {
    "cortex-m4": Core("cortex-m4", ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"),
                      "UC_CPU_ARM_CORTEX_M4", "Unicorn's Cortex-M4 model"),
    "cortex-m7": Core("cortex-m7", ("-mcpu=cortex-m7", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv5-d16"),
                      "UC_CPU_ARM_MAX", "Unicorn's ARMv8 'max' model in Thumb state (its M7 model rejects "
                                        "double-precision VFP)"),
}

_HARNESS = r"""/* freestanding harness: vector table, halt loop, the structs the emulator fills */
#include "@P@.h"

@P@_state sf_state;
@P@_input sf_input;
@P@_output sf_output;
uint32_t sf_fault;

void sf_halt(void) __attribute__((noreturn, section(".halt")));
void sf_halt(void) { for (;;) { __asm__ volatile ("bkpt #0"); } }
void sf_init(void) { @P@_init(&sf_state); }
void sf_step(void) { sf_fault = @P@_step(&sf_state, &sf_input, &sf_output); }

extern uint32_t __stack_top;
__attribute__((section(".vectors"), used)) const void *const sf_vectors[2] = {&__stack_top, (const void *)sf_halt};
"""

_LINKER = """/* flash at 0x08000000, RAM at 0x20000000 (no start-up copy: no .data to initialise) */
EXTERN(sf_init sf_step sf_vectors)
MEMORY { FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 1M  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 256K }
SECTIONS {
  .vectors 0x08000000 : { KEEP(*(.vectors)) } > FLASH
  .halt 0x08000100 : { KEEP(*(.halt)) } > FLASH
  .text : { *(.text*) *(.rodata*) } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  .data : { *(.data*) } > RAM AT > FLASH
  .bss (NOLOAD) : { *(.bss*) *(COMMON) } > RAM
  __stack_top = ORIGIN(RAM) + LENGTH(RAM);
}
"""


def toolchain() -> str | None:
    """``arm-none-eabi-gcc`` if installed (with newlib's headers), else None."""
    return shutil.which("arm-none-eabi-gcc")


def unicorn_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("unicorn") is not None


def missing() -> str | None:
    """Why the emulator cannot run here (None when it can)."""
    if toolchain() is None:
        return "arm-none-eabi-gcc is not installed (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"
    if not unicorn_available():
        return "the unicorn emulator is not installed (pip install unicorn; it is in symform's test extras)"
    return None


@dataclass(frozen=True)
class Image:
    """A linked image: its ELF, flat binary, symbol addresses and code size."""

    core: Core
    elf: Path
    binary: bytes
    symbols: dict
    text: int
    controller_text: int


def _run(cmd, cwd=None) -> str:
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise CodegenError(f"command failed ({r.returncode}): {' '.join(map(str, cmd))}\n{r.stdout}{r.stderr}")
    return r.stdout


def build_image(folder: GeneratedFolder, core: str, build_dir: str | Path, opt: str = "-O2") -> Image:
    """Cross-compile ``folder`` for ``core`` and link the freestanding image (module docstring)."""
    if core not in CORES:
        raise SymformError(f"core: expected one of {', '.join(map(repr, CORES))}, received {core!r}")
    cc = toolchain()
    if cc is None:
        raise CodegenError(missing())
    c = CORES[core]
    build = Path(build_dir)
    build.mkdir(parents=True, exist_ok=True)
    p = folder.spec.prefix
    write_text(build / "harness.c", _HARNESS.replace("@P@", p))
    write_text(build / "image.ld", _LINKER)
    from .cgen import compile_flags

    flags = [f for f in compile_flags(folder.spec.precision) if not f.startswith("-O")] + [opt] + list(c.flags) \
        + ["-ffunction-sections", "-fdata-sections"]
    objs = []
    for src in list(folder.sources) + [build / "harness.c"]:
        obj = build / (Path(src).stem + ".o")
        own = [f for f in flags if f != "-pedantic"] if src == build / "harness.c" else flags   # the vector table
        _run([cc, *own, "-I", str(folder.path), "-c", str(src), "-o", str(obj)])
        objs.append(obj)
    elf = build / f"{p}_{core}.elf"
    _run([cc, *c.flags, "-nostartfiles", "-nostdlib", "-T", str(build / "image.ld"), "-Wl,--gc-sections",
          "-o", str(elf), *map(str, objs), "-lm", "-lc", "-lgcc"])
    tool = cc[:-3]
    _run([tool + "objcopy", "-O", "binary", str(elf), str(build / "image.bin")])
    syms = {}
    for line in _run([tool + "nm", str(elf)]).splitlines():
        parts = line.split()
        if len(parts) == 3:
            syms[parts[2]] = int(parts[0], 16)
    sizes = _run([tool + "size", "-A", str(elf)])
    text = sum(int(m.group(2)) for m in re.finditer(r"^(\.text|\.vectors|\.halt)\s+(\d+)", sizes, re.M))
    ctrl_text = 0
    for obj in objs[:2]:
        out = _run([tool + "size", str(obj)]).splitlines()[1].split()
        ctrl_text += int(out[0])
    data = (build / "image.bin").read_bytes()
    if syms.get("sf_halt") != _STOP:  # pragma: no cover - fixed by the linker script
        raise CodegenError("the harness's halt loop is not where the linker script puts it")
    return Image(c, elf, data, syms, text, ctrl_text)


@dataclass(frozen=True)
class StepCount:
    """Instructions executed and stack bytes used by one call."""

    instructions: int
    stack: int


class Machine:
    """An emulated core running an :class:`Image`, with :class:`DiscreteController`'s step interface.

    Structures are laid out by the same ctypes mirror as :class:`~symform.codegen.cgen.CController`
    (ARM's AAPCS aligns ``float``, ``double`` and ``uint32_t`` as x86-64 does; the mirror has no
    pointer or ``long``), and their sizes are checked against the image's symbols.
    """

    def __init__(self, image: Image, spec, nx: int):
        import unicorn
        from unicorn import arm_const as A

        self.image, self.spec, self.nx = image, spec, int(nx)
        cpu = getattr(A, image.core.unicorn_cpu)
        self.uc = uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | (unicorn.UC_MODE_MCLASS
                                  if cpu != A.UC_CPU_ARM_MAX else 0), cpu)
        self._a_profile = cpu == A.UC_CPU_ARM_MAX
        uc.mem_map(FLASH, 0x100000)
        uc.mem_map(RAM, RAM_SIZE)
        uc.mem_write(FLASH, image.binary)
        if self._a_profile:
            uc.reg_write(A.UC_ARM_REG_C1_C0_2, uc.reg_read(A.UC_ARM_REG_C1_C0_2) | (0xF << 20))   # CP10/11
            uc.reg_write(A.UC_ARM_REG_FPEXC, 0x40000000)                                        # FPEXC.EN
        self.types = _ctypes_types(spec, self.nx)
        for name in ("state", "input", "output"):
            if f"sf_{name}" not in image.symbols:  # pragma: no cover - defined by the harness
                raise CodegenError(f"the image has no sf_{name}")
        self._count = 0
        uc.hook_add(unicorn.UC_HOOK_CODE, self._on_code, begin=FLASH, end=FLASH + 0x100000)
        self._A = A
        self.call("sf_init")
        self.real = ctypes.c_float if spec.precision == "float" else ctypes.c_double

    def _on_code(self, uc, address, size, user):
        self._count += 1

    def call(self, name: str) -> StepCount:
        """Call the harness function ``name`` (no arguments) and return what it cost."""
        A, uc = self._A, self.uc
        top = RAM + RAM_SIZE
        uc.mem_write(top - STACK, b"\xa5" * STACK)                    # paint the stack
        uc.reg_write(A.UC_ARM_REG_SP, top)
        uc.reg_write(A.UC_ARM_REG_LR, _STOP | 1)
        self._count = 0
        uc.emu_start(self.image.symbols[name] | 1, _STOP, timeout=0, count=10_000_000)
        if uc.reg_read(A.UC_ARM_REG_PC) & ~1 != _STOP:
            raise CodegenError(f"{name} did not return within 10^7 instructions")
        painted = bytes(uc.mem_read(top - STACK, STACK))
        used = STACK - (len(painted) - len(painted.lstrip(b"\xa5")))
        return StepCount(self._count - 1, used)                      # the halt instruction is not the call's

    def _write(self, name: str, obj) -> None:
        self.uc.mem_write(self.image.symbols[f"sf_{name}"], bytes(obj))

    def _read(self, name: str, cls):
        return cls.from_buffer_copy(bytes(self.uc.mem_read(self.image.symbols[f"sf_{name}"], ctypes.sizeof(cls))))

    def step(self, state: ControllerState, inp: ControllerInput) -> tuple[StepOutput, StepCount]:
        """One step on the emulated core: (the output, what it cost)."""
        from .cgen import CController

        t = self.types
        cs = t["state"]()
        cs.x[:self.nx] = [float(v) for v in state.x]
        cs.tick, cs.started, cs.faults = int(state.tick) % 2**32, int(bool(state.started)), int(state.faults)
        ci = CController._fill_input(_Filler(self.spec, t["input"]()), inp)
        self._write("state", cs)
        self._write("input", ci)
        cost = self.call("sf_step")
        co = self._read("output", t["output"])
        cs = self._read("state", t["state"])
        fault = int.from_bytes(bytes(self.uc.mem_read(self.image.symbols["sf_fault"], 4)), "little")
        msg = Message(np.array(co.msg.theta[:]), np.array(co.msg.omega[:]), np.array(co.msg.accel[:]),
                      int(co.msg.tick), int(co.msg.fault))
        new = ControllerState(np.array(cs.x[:self.nx], dtype=float), int(cs.tick), bool(cs.started), int(cs.faults))
        return StepOutput(np.array(co.torque[:]), np.array(co.torque_cmd[:]), msg, fault, new), cost


class _Filler:
    """What :meth:`CController._fill_input` needs: ``m`` and the ctypes input ``_ci``."""

    def __init__(self, spec, ci):
        self.m = spec.max_in_degree
        self._ci = ci
