"""C of the kernel, written from its CasADi instruction list (symform's own emitter).

CasADi's code generator writes, besides the arithmetic, ~35 helper and metadata functions
(``casadi_fmin``, ``*_n_in``, ``*_sparsity_out``, ``*_work``...) with external linkage, tests
real-valued flags as booleans (``a33?a27:0``, ``!a33``: ``-Werror=float-equal`` under PX4's
flags, clang's ``-Wfloat-conversion`` in float) and calls ``fminf``/``fmaxf``/``powf`` (libm
calls of ~100-250 instructions each on a Cortex-M4F). This module reads the same instruction
sequence (:func:`program`) and writes it as one function per kernel with CasADi's calling
convention and nothing else (:func:`kernel_sources`):

* conditions are tested as ``(c < 0 || c > 0)`` (``c != 0`` without a floating equality);
  comparisons give 0/1; ``fmin``/``fmax`` are inline ternaries (CasADi's own non-C99
  definition, the same value for non-NaN operands), ``sign`` likewise;
* single precision only (:func:`rewrite`, the double build stays CasADi's sequence and is
  bit-identical to CasADi): a division by a constant becomes a multiplication by its rounded
  reciprocal, and ``pow(x, 1/3)`` of a provably non-negative ``x`` becomes ``cbrtf(x)``
  (``powf`` of 1/3 rounded to binary32 is not the cube root anyway); both change results by
  round-off only, and the replay tolerance (:mod:`symform.codegen.errorbound`) emulates the
  rewritten sequence, not CasADi's;
* the ``arg``/``res`` pointers are read without NULL tests: the wrapper sets every one.

A :class:`Program` is the instruction list both the emitter and the error analysis read.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["OP_CBRT", "Instruction", "Program", "program", "rewrite", "kernel_sources"]

#: Pseudo-operation of a rewritten program: cube root (CasADi has none).
OP_CBRT = -1
_BOOL_OPS = {ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_NOT, ca.OP_AND, ca.OP_OR}


@dataclass(frozen=True)
class Instruction:
    """``op`` writing work entry ``out`` from ``ins`` (work entries; for OP_INPUT ``(input,
    entry)``; for OP_OUTPUT ``out = (output, entry)``), ``const`` for OP_CONST."""

    op: int
    out: tuple
    ins: tuple
    const: float = 0.0


@dataclass(frozen=True)
class Program:
    """An SX function's instruction list and its input/output sizes."""

    name: str
    instructions: tuple
    n_work: int
    in_sizes: tuple
    out_sizes: tuple
    in_names: tuple
    out_names: tuple


def program(fn: ca.Function, name: str | None = None) -> Program:
    """The instruction list of the SX function ``fn``."""
    ins = []
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        c = fn.instruction_constant(k) if op == ca.OP_CONST else 0.0
        ins.append(Instruction(op, tuple(fn.instruction_output(k)), tuple(fn.instruction_input(k)), float(c)))
    return Program(name or fn.name(), tuple(ins), int(fn.sz_w()),
                   tuple(fn.nnz_in(i) for i in range(fn.n_in())), tuple(fn.nnz_out(i) for i in range(fn.n_out())),
                   tuple(fn.name_in()), tuple(fn.name_out()))


def rewrite(prog: Program, precision: str) -> Program:
    """The single-precision rewrites of the module docstring (identity in double)."""
    if precision != "float":
        return prog
    out, consts, producer, nonneg = [], {}, {}, {}
    for ins in prog.instructions:
        new = ins
        if ins.op == ca.OP_DIV and ins.ins[1] in consts and consts[ins.ins[1]] != 0:
            # x / c -> x * (1/c), the reciprocal an inline constant (operand index -1)
            new = Instruction(ca.OP_MUL, ins.out, (ins.ins[0], -1), 1.0 / consts[ins.ins[1]])
        elif ins.op == ca.OP_CONSTPOW and ins.ins[1] in consts and abs(consts[ins.ins[1]] - 1.0 / 3.0) < 1e-15 \
                and nonneg.get(ins.ins[0], False):
            new = Instruction(OP_CBRT, ins.out, (ins.ins[0],))
        if ins.op == ca.OP_OUTPUT:
            out.append(new)
            continue
        o = ins.out[0]
        consts.pop(o, None)
        if ins.op == ca.OP_CONST:
            consts[o] = ins.const
        nn = ins.op in (ca.OP_FABS, ca.OP_SQ, ca.OP_SQRT) or ins.op in _BOOL_OPS or \
            (ins.op == ca.OP_CONST and ins.const >= 0) or \
            (ins.op == ca.OP_FMAX and any(nonneg.get(i, False) for i in ins.ins)) or \
            (ins.op in (ca.OP_MUL, ca.OP_DIV, ca.OP_ADD, ca.OP_FMIN) and all(nonneg.get(i, False) for i in ins.ins)) or \
            (ins.op in (ca.OP_CONSTPOW, ca.OP_POW) and nonneg.get(ins.ins[0], False)) or \
            (new.op == OP_CBRT)
        if ins.op == ca.OP_DIV and new.op == ca.OP_MUL:
            nn = nonneg.get(ins.ins[0], False) and new.const >= 0
        nonneg[o] = nn
        producer[o] = new
        out.append(new)
    return _without_dead_code(Program(prog.name, tuple(out), prog.n_work, prog.in_sizes, prog.out_sizes,
                                      prog.in_names, prog.out_names))


def _without_dead_code(prog: Program) -> Program:
    """Drop instructions whose result is overwritten or never read (a rewritten divisor's constant)."""
    live, keep = set(), []
    for ins in reversed(prog.instructions):
        if ins.op == ca.OP_OUTPUT:
            live.add(ins.ins[0])
            keep.append(ins)
            continue
        o = ins.out[0]
        if o not in live:
            continue
        live.discard(o)
        if ins.op not in (ca.OP_INPUT, ca.OP_CONST):
            live.update(i for i in ins.ins if i >= 0)
        keep.append(ins)
    return Program(prog.name, tuple(reversed(keep)), prog.n_work, prog.in_sizes, prog.out_sizes, prog.in_names,
                   prog.out_names)


def _lit(v: float, precision: str) -> str:
    if not np.isfinite(v):  # pragma: no cover - specs are validated finite
        raise ValueError(f"cannot write the non-finite constant {v!r} to C")
    if precision == "float":
        return np.format_float_scientific(np.float32(v), unique=True, trim="0") + "f"
    return f"{float(v):.17e}"


def _cond(a: str) -> str:
    return f"({a}<0 || {a}>0)"


def _expr(ins: Instruction, precision: str) -> str:
    """The C expression of one arithmetic instruction."""
    f = "f" if precision == "float" else ""
    a = f"a{ins.ins[0]}" if ins.ins else ""
    b = (f"a{ins.ins[1]}" if ins.ins[1] >= 0 else f"({_lit(ins.const, precision)})") if len(ins.ins) > 1 else ""
    one, zero = _lit(1.0, precision), _lit(0.0, precision)
    op = ins.op
    table = {
        ca.OP_ADD: f"{a}+{b}", ca.OP_SUB: f"{a}-{b}", ca.OP_MUL: f"{a}*{b}", ca.OP_DIV: f"{a}/{b}",
        ca.OP_NEG: f"-{a}", ca.OP_TWICE: f"{a}+{a}", ca.OP_SQ: f"{a}*{a}", ca.OP_INV: f"{one}/{a}",
        ca.OP_SQRT: f"sqrt{f}({a})", ca.OP_POW: f"pow{f}({a},{b})", ca.OP_CONSTPOW: f"pow{f}({a},{b})",
        OP_CBRT: f"cbrt{f}({a})", ca.OP_FABS: f"fabs{f}({a})",
        ca.OP_SIN: f"sin{f}({a})", ca.OP_COS: f"cos{f}({a})", ca.OP_EXP: f"exp{f}({a})", ca.OP_LOG: f"log{f}({a})",
        ca.OP_FMIN: f"{a}<{b} ? {a} : {b}", ca.OP_FMAX: f"{a}>{b} ? {a} : {b}",
        ca.OP_SIGN: f"{a}<0 ? -{one} : ({a}>0 ? {one} : {a})",
        ca.OP_LT: f"{a}<{b} ? {one} : {zero}", ca.OP_LE: f"{a}<={b} ? {one} : {zero}",
        ca.OP_EQ: f"({a}<{b} || {a}>{b}) ? {zero} : {one}", ca.OP_NE: f"({a}<{b} || {a}>{b}) ? {one} : {zero}",
        ca.OP_NOT: f"{_cond(a)} ? {zero} : {one}",
        ca.OP_AND: f"({_cond(a)} && {_cond(b)}) ? {one} : {zero}",
        ca.OP_OR: f"({_cond(a)} || {_cond(b)}) ? {one} : {zero}",
        ca.OP_IF_ELSE_ZERO: f"{_cond(a)} ? {b} : {zero}",
    }
    if op not in table:
        raise NotImplementedError(f"the kernel emitter has no C for CasADi operation {op}")
    return table[op]


def _function_c(prog: Program, precision: str) -> str:
    used = sorted({i.out[0] for i in prog.instructions if i.op != ca.OP_OUTPUT})
    lines = [f"/* {prog.name}: (" + ", ".join(f"{n}[{s}]" for n, s in zip(prog.in_names, prog.in_sizes))
             + ") -> (" + ", ".join(f"{n}[{s}]" for n, s in zip(prog.out_names, prog.out_sizes)) + ") */",
             f"int {prog.name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem)",
             "{"]
    for k in range(0, len(used), 12):
        lines.append("  casadi_real " + ", ".join(f"a{u}" for u in used[k:k + 12]) + ";")
    lines.append("  (void)iw; (void)w; (void)mem;")
    for ins in prog.instructions:
        if ins.op == ca.OP_INPUT:
            lines.append(f"  a{ins.out[0]}=arg[{ins.ins[0]}][{ins.ins[1]}];")
        elif ins.op == ca.OP_OUTPUT:
            lines.append(f"  res[{ins.out[0]}][{ins.out[1]}]=a{ins.ins[0]};")
        elif ins.op == ca.OP_CONST:
            lines.append(f"  a{ins.out[0]}={_lit(ins.const, precision)};")
        else:
            lines.append(f"  a{ins.out[0]}=({_expr(ins, precision)});")
    lines += ["  return 0;", "}", ""]
    return "\n".join(lines)


def kernel_sources(progs: list, name: str, precision: str, banner: str) -> tuple[str, str, dict]:
    """``(source, header, work)`` of the kernel file ``name`` holding the programs ``progs``.

    ``work`` gives each program's CasADi-convention sizes (``sz_arg``, ``sz_res``, ``sz_iw``,
    ``sz_w``: the work entries are locals, so ``sz_iw = sz_w = 0``).
    """
    real = "float" if precision == "float" else "double"
    guard = name.upper() + "_H"
    h = [banner.format(name=name + ".h"), f"#ifndef {guard}", f"#define {guard}", "",
         "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
         "#ifndef casadi_real", f"#define casadi_real {real}", "#endif",
         "#ifndef casadi_int", "#define casadi_int int", "#endif", ""]
    work = {}
    for p in progs:
        sizes = {"sz_arg": len(p.in_sizes), "sz_res": len(p.out_sizes), "sz_iw": 0, "sz_w": 0}
        work[p.name] = sizes
        for k, v in sizes.items():
            h.append(f"#define {p.name}_{k.upper()} {v}")
        h.append(f"int {p.name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);")
        h.append("")
    h += ["#ifdef __cplusplus", '} /* extern "C" */', "#endif", "", f"#endif /* {guard} */", ""]
    c = [banner.format(name=name + ".c"), f'#include "{name}.h"', "", "#include <math.h>", ""]
    for p in progs:
        c.append(_function_c(p, precision))
    return "\n".join(c), "\n".join(h), work
