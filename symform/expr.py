"""Restricted expression language for scenario files.

Scenario files (TOML) hold short formulas written by users, such as the
disturbance ``D_i(Θ_i, Ω_i, t)`` of one axis (``"0.3*sin(phi*t) + 1.5*sin(0.5*t)"``)
or the leader trajectory ``Θ0(t)`` (``"0.2*sin(0.5*t)"``).  This module turns such
text into an immutable syntax tree with a hand-written tokenizer and a
recursive-descent parser whose recursion is bounded by an explicit nesting
limit.  Nothing in the text is ever executed: the module never hands text to
Python's evaluator, compiler or ``ast`` module, nor to SymPy's string parser.
The tree is then translated explicitly, node by node, to CasADi, SymPy or NumPy.

Grammar (whitespace `` \\t\\n\\r\\f\\v`` is allowed between tokens)::

    expression := term (("+" | "-") term)*
    term       := unary (("*" | "/") unary)*
    unary      := ("+" | "-") unary | power
    power      := primary (("^" | "**") unary)?         # right-associative
    primary    := number | symbol | constant
                | function "(" [expression ("," expression)*] ")"
                | "(" expression ")"
    number     := digits ["." [digits]] [exponent] | "." digits [exponent]
    exponent   := ("e" | "E") ["+" | "-"] digits

so ``-x^2 == -(x^2)``, ``2^3^2 == 2^9`` and ``x^-2`` is allowed.  The exponent of
a power must be a constant expression (numbers, ``pi``, ``e``, ``+ - * / ^`` and
signs) whose value is finite with ``|value| <= 64``.

Limits: at most 2000 characters, nesting depth (parentheses, calls, unary signs
and powers) at most 64, at most 2000 nodes, and exact rational arithmetic of at
most 8192 bits (so that the exact SymPy translation stays cheap).
"""
from __future__ import annotations

import math
import operator
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field as dc_field
from fractions import Fraction
from types import MappingProxyType
from typing import Any, Union

import numpy as np

from symform.errors import ExpressionError

__all__ = ["CONSTANTS", "FUNCTIONS", "Expr", "parse"]

#: Whitelisted function names and their arity.
FUNCTIONS: Mapping[str, int] = MappingProxyType(
    {
        "sin": 1, "cos": 1, "tan": 1,
        "asin": 1, "acos": 1, "atan": 1,
        "sinh": 1, "cosh": 1, "tanh": 1,
        "exp": 1, "log": 1, "sqrt": 1, "abs": 1, "sign": 1,
        "atan2": 2, "min": 2, "max": 2,
    }
)

#: Named constants and their double-precision values.
CONSTANTS: Mapping[str, float] = MappingProxyType({"pi": math.pi, "e": math.e})

# --------------------------------------------------------------------------- limits
_MAX_TEXT_LENGTH = 2000
_MAX_DEPTH = 64
_MAX_NODES = 2000
_MAX_EXPONENT = 64.0
# Upper bound on the size (in bits) of the exact rationals SymPy may have to
# build (numerators and denominators of literals, multiplied by the exponents of
# the powers that contain them).  SymPy's automatic evaluation of, e.g., sqrt of
# a 13000-bit rational takes about a second; 8192 bits keeps every translation
# well below that while leaving room for any realistic literal.
_MAX_EXACT_BITS = 8192
_MAX_QUOTED = 40  # longest token quoted verbatim in an error message

_IDENT_START = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz_")
_IDENT_CHARS = _IDENT_START | frozenset("0123456789")
_DIGITS = frozenset("0123456789")
_WHITESPACE = frozenset(" \t\n\r\f\v")
_SINGLE_OPS = frozenset("+-*/^(),")

# hints for characters that users (or attackers) are likely to try
_BAD_CHAR_HINTS = {
    ".": "'.' is only allowed inside a number such as 0.5 (attribute access is not allowed)",
    "[": "indexing is not allowed",
    "]": "indexing is not allowed",
    "{": "braces are not allowed",
    "}": "braces are not allowed",
    "'": "strings are not allowed",
    '"': "strings are not allowed",
    "`": "backticks are not allowed",
    "=": "assignments and comparisons are not allowed",
    "<": "comparisons are not allowed",
    ">": "comparisons are not allowed",
    "!": "comparisons and negations are not allowed",
    ";": "statement separators are not allowed",
    ":": "':' (slices, lambdas, annotations) is not allowed",
    "@": "'@' is not allowed",
    "%": "the modulo operator is not supported",
    "&": "bitwise operators are not allowed",
    "|": "bitwise operators are not allowed",
    "~": "bitwise operators are not allowed",
    "#": "comments are not allowed",
    "\\": "backslashes are not allowed",
    "$": "'$' is not allowed",
    "?": "'?' is not allowed",
}
_ALLOWED_SUMMARY = "allowed are numbers, names, the operators + - * / ^ **, parentheses and ',' between function arguments"


# --------------------------------------------------------------------------- AST
@dataclass(frozen=True)
class Num:
    """A non-negative numeric literal, kept as its exact decimal value."""

    exact: Fraction
    value: float = dc_field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", float(self.exact))


@dataclass(frozen=True)
class Sym:
    """A symbol (a variable supplied through ``env``)."""

    name: str


@dataclass(frozen=True)
class Const:
    """A named constant (``pi`` or ``e``)."""

    name: str


@dataclass(frozen=True)
class Neg:
    """Unary minus."""

    operand: "Node"


@dataclass(frozen=True)
class Sum:
    """A left-associative chain ``a ± b ± c ...`` (``len(ops) == len(operands) - 1``)."""

    operands: tuple["Node", ...]
    ops: tuple[str, ...]  # each "+" or "-"


@dataclass(frozen=True)
class Prod:
    """A left-associative chain ``a */ b */ c ...`` (``len(ops) == len(operands) - 1``)."""

    operands: tuple["Node", ...]
    ops: tuple[str, ...]  # each "*" or "/"


@dataclass(frozen=True)
class Pow:
    """``base ^ exponent`` with a constant exponent.

    ``value`` is the exponent in double precision, ``exact`` its exact rational
    value when it can be computed exactly (it contains no ``pi``/``e`` and only
    integer inner powers), else ``None``.
    """

    base: "Node"
    exponent: "Node"
    value: float = dc_field(compare=False, repr=False)
    exact: Fraction | None = dc_field(compare=False, repr=False)


@dataclass(frozen=True)
class Call:
    """A call of a whitelisted function."""

    func: str
    args: tuple["Node", ...]


Node = Union[Num, Sym, Const, Neg, Sum, Prod, Pow, Call]


# --------------------------------------------------------------------------- tokens
@dataclass(frozen=True)
class _Token:
    kind: str  # "num", "name", "op", "bad", "end"
    text: str
    pos: int  # 0-based character offset
    what: str = ""  # for "bad" tokens: what was found, e.g. "unexpected character '@'"
    why: str = ""  # for "bad" tokens: why it is rejected


def _quote(text: str) -> str:
    if len(text) > _MAX_QUOTED:
        text = text[:_MAX_QUOTED] + "..."
    return repr(text)


def _describe(tok: _Token) -> str:
    return "the end of the expression" if tok.kind == "end" else _quote(tok.text)


def _tokenize(text: str) -> list[_Token]:
    """Split ``text`` into tokens.

    The first invalid character stops tokenization and becomes a ``"bad"``
    token, so that the parser reports errors in reading order.
    """
    tokens: list[_Token] = []
    n = len(text)
    i = 0
    while i < n:
        c = text[i]
        if c in _WHITESPACE:
            i += 1
            continue
        start = i
        if c in _DIGITS or (c == "." and i + 1 < n and text[i + 1] in _DIGITS):
            while i < n and text[i] in _DIGITS:
                i += 1
            if i < n and text[i] == ".":
                i += 1
                while i < n and text[i] in _DIGITS:
                    i += 1
            if i < n and text[i] in "eE":
                j = i + 1
                if j < n and text[j] in "+-":
                    j += 1
                if j < n and text[j] in _DIGITS:
                    while j < n and text[j] in _DIGITS:
                        j += 1
                    i = j
            literal = text[start:i]
            if i < n and (text[i] in _IDENT_CHARS or text[i] == "."):
                j = i
                while j < n and (text[j] in _IDENT_CHARS or text[j] == "."):
                    j += 1
                tokens.append(
                    _Token(
                        "bad",
                        text[start:j],
                        start,
                        f"malformed number {_quote(text[start:j])}",
                        f"the number {_quote(literal)} is directly followed by {_quote(text[i])} (implicit "
                        "multiplication is not supported; write '*' between factors)",
                    )
                )
                break
            tokens.append(_Token("num", literal, start))
            continue
        if c in _IDENT_START:
            while i < n and text[i] in _IDENT_CHARS:
                i += 1
            tokens.append(_Token("name", text[start:i], start))
            continue
        if c == "*" and i + 1 < n and text[i + 1] == "*":
            tokens.append(_Token("op", "**", start))
            i += 2
            continue
        if c in _SINGLE_OPS:
            tokens.append(_Token("op", c, start))
            i += 1
            continue
        # anything else is rejected
        if c in _BAD_CHAR_HINTS:
            hint = _BAD_CHAR_HINTS[c]
        elif not c.isascii():
            hint = f"non-ASCII character U+{ord(c):04X} is not allowed; use the ASCII operators + - * / ^"
        else:
            hint = _ALLOWED_SUMMARY
        tokens.append(_Token("bad", c, start, f"unexpected character {_quote(c)}", hint))
        break
    else:
        tokens.append(_Token("end", "", n))
    if tokens[-1].kind == "bad":
        tokens.append(_Token("end", "", n))
    return tokens


# --------------------------------------------------------------------------- constant exponents
class _ConstError(Exception):
    """Internal: a constant sub-expression cannot be evaluated."""


def _fraction_bits(q: Fraction) -> int:
    return q.numerator.bit_length() + q.denominator.bit_length() + 1


def _const_eval(node: Node) -> tuple[float, Fraction | None]:
    """Evaluate a symbol-free, call-free subtree with overflow checks.

    Returns the double-precision value and, when available, the exact value.
    Raises :class:`_ConstError` on overflow, division by zero or a non-real
    result.  Recursion depth is bounded by the parser's nesting limit.
    """
    if isinstance(node, Num):
        return node.value, node.exact
    if isinstance(node, Const):
        return CONSTANTS[node.name], None
    if isinstance(node, Neg):
        v, x = _const_eval(node.operand)
        return -v, (None if x is None else -x)
    if isinstance(node, (Sum, Prod)):
        v, x = _const_eval(node.operands[0])
        for op, operand in zip(node.ops, node.operands[1:]):
            w, y = _const_eval(operand)
            if op == "+":
                v, x = v + w, (None if x is None or y is None else x + y)
            elif op == "-":
                v, x = v - w, (None if x is None or y is None else x - y)
            elif op == "*":
                v, x = v * w, (None if x is None or y is None else x * y)
            else:
                if w == 0.0:
                    raise _ConstError("divides by zero")
                v, x = v / w, (None if x is None or y is None or y == 0 else x / y)
            if not math.isfinite(v):
                raise _ConstError("overflows double precision")
        return v, x
    if isinstance(node, Pow):
        b, x = _const_eval(node.base)
        try:
            v = math.pow(b, node.value)
        except OverflowError:
            raise _ConstError("overflows double precision") from None
        except ValueError:
            raise _ConstError(
                "is not a real number (a negative base with a fractional exponent, or zero to a negative power)"
            ) from None
        if not math.isfinite(v):
            raise _ConstError("overflows double precision")
        exact: Fraction | None = None
        e = node.exact
        if x is not None and e is not None and e.denominator == 1:
            k = e.numerator
            if not (x == 0 and k < 0) and _fraction_bits(x) * max(1, abs(k)) <= _MAX_EXACT_BITS:
                exact = x**k
        return v, exact
    # Sym and Call are excluded by the parser before evaluation
    raise _ConstError("is not constant")


def _first_of(node: Node, kinds: tuple[type, ...]) -> Node | None:
    """First node (pre-order) of one of ``kinds`` in ``node``, or ``None``."""
    if isinstance(node, kinds):
        return node
    if isinstance(node, Neg):
        return _first_of(node.operand, kinds)
    if isinstance(node, (Sum, Prod)):
        children: tuple[Node, ...] = node.operands
    elif isinstance(node, Pow):
        children = (node.base, node.exponent)
    elif isinstance(node, Call):
        children = node.args
    else:
        return None
    for child in children:
        found = _first_of(child, kinds)
        if found is not None:
            return found
    return None


# --------------------------------------------------------------------------- parser
class _Parser:
    """Recursive-descent parser; recursion is bounded by ``_MAX_DEPTH``.

    Every ``_parse_*`` method returns ``(node, cost)`` where ``cost`` is an
    upper estimate of the bits of exact rational arithmetic the node needs.
    """

    def __init__(self, text: str, symbols: frozenset[str], field: str):
        self.text = text
        self.symbols = symbols
        self.field = field
        self.tokens = _tokenize(text)
        self.i = 0
        self.depth = 0
        self.nodes = 0

    # ---- helpers
    def _where(self, pos: int) -> str:
        if "\n" in self.text:
            line = self.text.count("\n", 0, pos) + 1
            col = pos - (self.text.rfind("\n", 0, pos) + 1) + 1
            return f"line {line}, column {col}"
        return f"column {pos + 1}"

    def error(self, message: str) -> ExpressionError:
        return ExpressionError(f"{self.field}: {message}")

    def peek(self) -> _Token:
        return self.tokens[self.i]

    def advance(self) -> _Token:
        tok = self.tokens[self.i]
        if tok.kind != "end":
            self.i += 1
        return tok

    def is_op(self, *ops: str) -> bool:
        tok = self.tokens[self.i]
        return tok.kind == "op" and tok.text in ops

    def enter(self, tok: _Token) -> None:
        self.depth += 1
        if self.depth > _MAX_DEPTH:
            raise self.error(
                f"expression nested too deeply at {self._where(tok.pos)} ({_quote(tok.text)}): the limit is "
                f"{_MAX_DEPTH} levels of parentheses, function calls, unary signs and powers; "
                f"received {self.depth} levels"
            )

    def leave(self) -> None:
        self.depth -= 1

    def count(self, k: int, tok: _Token) -> None:
        self.nodes += k
        if self.nodes > _MAX_NODES:
            raise self.error(
                f"expression too large: the limit is {_MAX_NODES} nodes; received more than "
                f"{_MAX_NODES} by {self._where(tok.pos)} ({_quote(tok.text)})"
            )

    def check_cost(self, cost: int, tok: _Token) -> int:
        if cost > _MAX_EXACT_BITS:
            raise self.error(
                f"numbers too large for exact arithmetic at {self._where(tok.pos)} ({_quote(tok.text)}): "
                f"the limit is {_MAX_EXACT_BITS} bits of exact rational arithmetic (digits of the numbers "
                f"times the exponents of the powers that contain them); received about {cost} bits"
            )
        return cost

    def bad_token(self, tok: _Token) -> ExpressionError:
        return self.error(f"{tok.what} at {self._where(tok.pos)}; {tok.why}")

    def expected_operand(self, tok: _Token) -> ExpressionError:
        if tok.kind == "bad":
            return self.bad_token(tok)
        return self.error(
            f"expected a number, a name, '(' or a sign at {self._where(tok.pos)}; received {_describe(tok)}"
        )

    def unknown_name(self, tok: _Token) -> ExpressionError:
        syms = sorted(self.symbols)
        if not syms:
            what = "no symbols are allowed here"
            expected = f"expected a number, a constant ({', '.join(CONSTANTS)}) or a function"
        else:
            what = ""
            listed = ", ".join(syms)
            kind = "the symbol" if len(syms) == 1 else "one of the symbols"
            expected = f"expected a number, {kind} {listed}, a constant ({', '.join(CONSTANTS)}) or a function"
        funcs = ", ".join(sorted(FUNCTIONS))
        msg = f"unknown name {_quote(tok.text)} at {self._where(tok.pos)}; {expected} ({funcs})"
        if what:
            msg += f"; {what}"
        return self.error(msg)

    # ---- grammar
    def parse(self) -> Node:
        first = self.peek()
        if first.kind == "end":
            raise self.error("empty expression: expected a formula such as '0.2*sin(0.5*t)', received an empty text")
        node, _ = self._parse_expression()
        tok = self.peek()
        if tok.kind != "end":
            if tok.kind == "bad":
                raise self.bad_token(tok)
            if tok.kind == "op" and tok.text == ")":
                raise self.error(f"unmatched ')' at {self._where(tok.pos)}")
            if tok.kind == "op" and tok.text == ",":
                raise self.error(
                    f"unexpected ',' at {self._where(tok.pos)}: commas are only allowed between function arguments"
                )
            raise self.error(
                f"unexpected {_describe(tok)} at {self._where(tok.pos)} after a complete expression; expected "
                "an operator (+ - * / ^) or the end of the expression (implicit multiplication is not supported)"
            )
        return node

    def _parse_expression(self) -> tuple[Node, int]:
        return self._parse_chain(("+", "-"), self._parse_term, Sum)

    def _parse_term(self) -> tuple[Node, int]:
        return self._parse_chain(("*", "/"), self._parse_unary, Prod)

    def _parse_chain(
        self, ops: tuple[str, ...], sub: Callable[[], tuple[Node, int]], cls: type
    ) -> tuple[Node, int]:
        node, cost = sub()
        operands = [node]
        found: list[str] = []
        while self.is_op(*ops):
            tok = self.advance()
            found.append(tok.text)
            self.count(1, tok)
            child, c = sub()
            operands.append(child)
            cost = self.check_cost(cost + c, tok)
        if not found:
            return node, cost
        return cls(tuple(operands), tuple(found)), cost

    def _parse_unary(self) -> tuple[Node, int]:
        if self.is_op("+", "-"):
            tok = self.advance()
            self.enter(tok)
            operand, cost = self._parse_unary()
            self.leave()
            if tok.text == "+":
                return operand, cost
            self.count(1, tok)
            return Neg(operand), cost
        return self._parse_power()

    def _parse_power(self) -> tuple[Node, int]:
        base, base_cost = self._parse_primary()
        if not self.is_op("^", "**"):
            return base, base_cost
        tok = self.advance()
        self.enter(tok)
        exponent, exp_cost = self._parse_unary()
        self.leave()
        self.count(1, tok)
        where = f"{_quote(tok.text)} at {self._where(tok.pos)}"
        offender = _first_of(exponent, (Sym, Call))
        if isinstance(offender, Sym):
            raise self.error(
                f"variable exponent: the exponent of {where} depends on {_quote(offender.name)}, but exponents "
                "must be constant (numbers, pi, e, + - * / ^); for a variable exponent write "
                "exp(log(base)*exponent)"
            )
        if isinstance(offender, Call):
            raise self.error(
                f"the exponent of {where} calls {_quote(offender.func)}, but exponents must be constant "
                "expressions of numbers, pi, e and + - * / ^ (no function calls)"
            )
        try:
            value, exact = _const_eval(exponent)
        except _ConstError as exc:
            raise self.error(f"the constant exponent of {where} {exc}") from None
        if abs(value) > _MAX_EXPONENT:
            raise self.error(
                f"exponent too large: the exponent of {where} must satisfy |exponent| <= {_MAX_EXPONENT:g}; "
                f"received {value:.17g}"
            )
        cost = self.check_cost(base_cost * max(1, math.ceil(abs(value))) + exp_cost, tok)
        return Pow(base, exponent, value, exact), cost

    def _parse_primary(self) -> tuple[Node, int]:
        tok = self.peek()
        if tok.kind == "num":
            self.advance()
            self.count(1, tok)
            num = self._number(tok)
            return num, self.check_cost(_fraction_bits(num.exact), tok)
        if tok.kind == "name":
            self.advance()
            self.count(1, tok)
            name = tok.text
            if name in FUNCTIONS:
                return self._parse_call(tok)
            if name in CONSTANTS or name in self.symbols:
                if self.is_op("("):
                    kind = "constant" if name in CONSTANTS else "symbol"
                    raise self.error(
                        f"{_quote(name)} at {self._where(tok.pos)} is a {kind}, not a function; it cannot be "
                        "followed by '(' (implicit multiplication is not supported; write '*')"
                    )
                return (Const(name) if name in CONSTANTS else Sym(name)), 1
            raise self.unknown_name(tok)
        if tok.kind == "op" and tok.text == "(":
            self.advance()
            self.enter(tok)
            node, cost = self._parse_expression()
            close = self.peek()
            if not (close.kind == "op" and close.text == ")"):
                if close.kind == "bad":
                    raise self.bad_token(close)
                if close.kind == "op" and close.text == ",":
                    raise self.error(
                        f"unexpected ',' at {self._where(close.pos)}: commas are only allowed between function "
                        "arguments"
                    )
                raise self.error(
                    f"missing ')' for the '(' at {self._where(tok.pos)}: expected ')' or an operator at "
                    f"{self._where(close.pos)}, received {_describe(close)}"
                )
            self.advance()
            self.leave()
            return node, cost
        raise self.expected_operand(tok)

    def _parse_call(self, name_tok: _Token) -> tuple[Node, int]:
        name = name_tok.text
        arity = FUNCTIONS[name]
        open_tok = self.peek()
        if not (open_tok.kind == "op" and open_tok.text == "("):
            if open_tok.kind == "bad":
                raise self.bad_token(open_tok)
            raise self.error(
                f"function {_quote(name)} at {self._where(name_tok.pos)} must be called with parentheses, "
                f"e.g. {name}({', '.join(['t'] * arity)}); received {_describe(open_tok)} after it"
            )
        self.advance()
        self.enter(name_tok)
        args: list[Node] = []
        cost = 1
        if not self.is_op(")"):
            while True:
                arg, c = self._parse_expression()
                args.append(arg)
                cost = self.check_cost(cost + c, name_tok)
                if self.is_op(","):
                    self.advance()
                    continue
                break
        close = self.peek()
        if not (close.kind == "op" and close.text == ")"):
            if close.kind == "bad":
                raise self.bad_token(close)
            raise self.error(
                f"missing ')' for the call of {_quote(name)} at {self._where(name_tok.pos)}: expected ',' or ')' "
                f"at {self._where(close.pos)}, received {_describe(close)}"
            )
        self.advance()
        self.leave()
        if len(args) != arity:
            raise self.error(
                f"function {_quote(name)} at {self._where(name_tok.pos)} expected {arity} "
                f"argument{'s' if arity != 1 else ''}, received {len(args)}"
            )
        return Call(name, tuple(args)), cost

    def _number(self, tok: _Token) -> Num:
        literal = tok.text
        mantissa, _, exp_text = literal.replace("E", "e").partition("e")
        int_part, _, frac_part = mantissa.partition(".")
        digits = (int_part + frac_part).lstrip("0")
        value = float(literal)  # the literal is validated ASCII [0-9.eE+-] text
        if not math.isfinite(value):
            raise self.error(
                f"number {_quote(literal)} at {self._where(tok.pos)} overflows: numbers must be finite "
                f"(at most about {np.finfo(float).max:.3g}); received a value that rounds to infinity"
            )
        if not digits:
            return Num(Fraction(0))
        if value == 0.0:
            raise self.error(
                f"number {_quote(literal)} at {self._where(tok.pos)} underflows: it is not zero but rounds to "
                f"0 in double precision (the smallest positive number is about {5e-324:.3g})"
            )
        # The float is finite and non-zero, so the decimal exponent is bounded
        # by the text length plus ~330 and the power of ten below is cheap.
        scale = (int(exp_text) if exp_text else 0) - len(frac_part)
        m = int(digits)
        exact = Fraction(m * 10**scale) if scale >= 0 else Fraction(m, 10**-scale)
        return Num(exact)


# --------------------------------------------------------------------------- printer
_PREC = {Sum: 1, Prod: 2, Neg: 3, Pow: 4}
_ATOM_PREC = 5


def _prec(node: Node) -> int:
    return _PREC.get(type(node), _ATOM_PREC)


def _format_number(q: Fraction) -> str:
    """Shortest-ish decimal text whose exact value is ``q`` (a decimal fraction)."""
    if q == 0:
        return "0"
    num, den = q.numerator, q.denominator
    twos = fives = 0
    while den % 2 == 0:
        den //= 2
        twos += 1
    while den % 5 == 0:
        den //= 5
        fives += 1
    if den != 1:  # not produced by the parser; fall back to a division
        return f"({num}/{q.denominator})"
    k = max(twos, fives)
    mant = num * 10**k // q.denominator
    exp10 = -k
    while mant % 10 == 0:
        mant //= 10
        exp10 += 1
    digits = str(mant)
    if 0 <= exp10 and len(digits) + exp10 <= 16:
        return digits + "0" * exp10
    if exp10 < 0 and -exp10 <= len(digits) + 5:
        if -exp10 < len(digits):
            return f"{digits[:exp10]}.{digits[exp10:]}"
        return "0." + "0" * (-exp10 - len(digits)) + digits
    sci = exp10 + len(digits) - 1
    head = digits[0] + ("." + digits[1:] if len(digits) > 1 else "")
    return f"{head}e{sci}"


def _to_text(node: Node) -> str:
    if isinstance(node, Num):
        return _format_number(node.exact)
    if isinstance(node, (Sym, Const)):
        return node.name
    if isinstance(node, Call):
        return f"{node.func}({', '.join(_to_text(a) for a in node.args)})"
    if isinstance(node, Neg):
        inner = _to_text(node.operand)
        # Parentheses around sums/products keep the tree; around a nested sign they only help reading.
        return f"-({inner})" if _prec(node.operand) <= _PREC[Neg] else f"-{inner}"
    if isinstance(node, Pow):
        base = _to_text(node.base)
        if _prec(node.base) <= _PREC[Pow]:
            base = f"({base})"
        exponent = _to_text(node.exponent)
        if _prec(node.exponent) <= _PREC[Prod]:
            exponent = f"({exponent})"
        return f"{base}^{exponent}"
    if isinstance(node, (Sum, Prod)):
        own = _prec(node)
        sep = {"+": " + ", "-": " - ", "*": "*", "/": "/"}
        parts = []
        for idx, operand in enumerate(node.operands):
            text = _to_text(operand)
            p = _prec(operand)
            # a nested chain of the same or lower level only exists through explicit parentheses
            if p <= own or (idx > 0 and isinstance(operand, Neg)):
                text = f"({text})"
            if idx > 0:
                parts.append(sep[node.ops[idx - 1]])
            parts.append(text)
        return "".join(parts)
    raise TypeError(f"not an expression node: {node!r}")


def _collect_symbols(node: Node, out: set[str]) -> None:
    if isinstance(node, Sym):
        out.add(node.name)
    elif isinstance(node, Neg):
        _collect_symbols(node.operand, out)
    elif isinstance(node, (Sum, Prod)):
        for child in node.operands:
            _collect_symbols(child, out)
    elif isinstance(node, Pow):
        _collect_symbols(node.base, out)
        _collect_symbols(node.exponent, out)
    elif isinstance(node, Call):
        for child in node.args:
            _collect_symbols(child, out)


# --------------------------------------------------------------------------- backends
class _Backend:
    """Translation of each node kind into one target library."""

    def num(self, node: Num) -> Any: ...
    def const(self, name: str) -> Any: ...
    def neg(self, a: Any) -> Any: ...
    def binary(self, op: str, a: Any, b: Any) -> Any: ...
    def sum(self, first: Any, rest: list[tuple[str, Any]]) -> Any:
        acc = first
        for op, value in rest:
            acc = self.binary(op, acc, value)
        return acc

    prod = sum

    def power(self, base: Any, node: Pow) -> Any: ...
    def call(self, func: str, args: list[Any]) -> Any: ...


def _evaluate(node: Node, backend: _Backend, env: Mapping[str, Any]) -> Any:
    if isinstance(node, Num):
        return backend.num(node)
    if isinstance(node, Sym):
        return env[node.name]
    if isinstance(node, Const):
        return backend.const(node.name)
    if isinstance(node, Neg):
        return backend.neg(_evaluate(node.operand, backend, env))
    if isinstance(node, Sum):
        vals = [_evaluate(c, backend, env) for c in node.operands]
        return backend.sum(vals[0], list(zip(node.ops, vals[1:])))
    if isinstance(node, Prod):
        vals = [_evaluate(c, backend, env) for c in node.operands]
        return backend.prod(vals[0], list(zip(node.ops, vals[1:])))
    if isinstance(node, Pow):
        return backend.power(_evaluate(node.base, backend, env), node)
    if isinstance(node, Call):
        return backend.call(node.func, [_evaluate(a, backend, env) for a in node.args])
    raise TypeError(f"not an expression node: {node!r}")


_BINARY = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv}


def _integer_exponent(value: float) -> int | None:
    return int(value) if float(value).is_integer() else None


class _CasadiBackend(_Backend):
    """CasADi translation; constants are Python floats.

    Operations whose operands are all Python floats are evaluated through
    ``casadi.DM`` so that they follow IEEE semantics (``1/0 -> inf``) like the
    symbolic ones instead of raising ``ZeroDivisionError``/``OverflowError`` or
    returning complex numbers.
    """

    def __init__(self) -> None:
        import casadi

        self.ca = casadi
        self.funcs: dict[str, Callable[..., Any]] = {
            "sin": casadi.sin, "cos": casadi.cos, "tan": casadi.tan,
            "asin": casadi.asin, "acos": casadi.acos, "atan": casadi.atan,
            "sinh": casadi.sinh, "cosh": casadi.cosh, "tanh": casadi.tanh,
            "exp": casadi.exp, "log": casadi.log, "sqrt": casadi.sqrt,
            "abs": casadi.fabs, "sign": casadi.sign,
            "atan2": casadi.atan2, "min": casadi.fmin, "max": casadi.fmax,
        }

    def _apply(self, f: Callable[..., Any], *args: Any) -> Any:
        if all(isinstance(a, (int, float)) for a in args):
            return float(f(*(self.ca.DM(a) for a in args)))
        return f(*args)

    def num(self, node: Num) -> Any:
        return node.value

    def const(self, name: str) -> Any:
        return float(CONSTANTS[name])

    def neg(self, a: Any) -> Any:
        return -a

    def binary(self, op: str, a: Any, b: Any) -> Any:
        return self._apply(_BINARY[op], a, b)

    def power(self, base: Any, node: Pow) -> Any:
        k = _integer_exponent(node.value)
        exponent: float | int = k if k is not None else float(node.value)
        return self._apply(lambda b: b**exponent, base)

    def call(self, func: str, args: list[Any]) -> Any:
        return self._apply(self.funcs[func], *args)


class _SympyBackend(_Backend):
    """SymPy translation; literals are exact rationals."""

    def __init__(self) -> None:
        import sympy

        self.sp = sympy
        self.funcs: dict[str, Callable[..., Any]] = {
            "sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan,
            "asin": sympy.asin, "acos": sympy.acos, "atan": sympy.atan,
            "sinh": sympy.sinh, "cosh": sympy.cosh, "tanh": sympy.tanh,
            "exp": sympy.exp, "log": sympy.log, "sqrt": sympy.sqrt,
            "abs": sympy.Abs, "sign": sympy.sign,
            "atan2": sympy.atan2, "min": sympy.Min, "max": sympy.Max,
        }

    def num(self, node: Num) -> Any:
        return self.sp.Rational(node.exact.numerator, node.exact.denominator)

    def const(self, name: str) -> Any:
        return self.sp.pi if name == "pi" else self.sp.E

    def neg(self, a: Any) -> Any:
        return -a

    def sum(self, first: Any, rest: list[tuple[str, Any]]) -> Any:
        return self.sp.Add(first, *[(v if op == "+" else -v) for op, v in rest])

    def prod(self, first: Any, rest: list[tuple[str, Any]]) -> Any:
        return self.sp.Mul(first, *[(v if op == "*" else self.sp.Pow(v, -1)) for op, v in rest])

    def power(self, base: Any, node: Pow) -> Any:
        if node.exact is not None:
            exponent = self.sp.Rational(node.exact.numerator, node.exact.denominator)
        else:
            exponent = _evaluate(node.exponent, self, {})
        return self.sp.Pow(base, exponent)

    def call(self, func: str, args: list[Any]) -> Any:
        return self.funcs[func](*args)


class _NumpyBackend(_Backend):
    """Vectorised NumPy evaluation with IEEE semantics."""

    funcs: dict[str, Callable[..., Any]] = {
        "sin": np.sin, "cos": np.cos, "tan": np.tan,
        "asin": np.arcsin, "acos": np.arccos, "atan": np.arctan,
        "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh,
        "exp": np.exp, "log": np.log, "sqrt": np.sqrt,
        "abs": np.abs, "sign": np.sign,
        "atan2": np.arctan2, "min": np.minimum, "max": np.maximum,
    }

    def num(self, node: Num) -> Any:
        return np.float64(node.value)

    def const(self, name: str) -> Any:
        return np.float64(CONSTANTS[name])

    def neg(self, a: Any) -> Any:
        return np.negative(a)

    def binary(self, op: str, a: Any, b: Any) -> Any:
        return _BINARY[op](a, b)

    def power(self, base: Any, node: Pow) -> Any:
        k = _integer_exponent(node.value)
        return np.power(base, float(k) if k is not None else node.value)

    def call(self, func: str, args: list[Any]) -> Any:
        return self.funcs[func](*args)


# --------------------------------------------------------------------------- public API
@dataclass(frozen=True)
class Expr:
    """A parsed, immutable expression.

    Equality and hashing are structural: two ``Expr`` are equal when their
    syntax trees are equal, whatever their original text or field name.

    Attributes
    ----------
    text : str
        The original text.
    symbols_used : frozenset of str
        The symbols that occur in the expression.
    tree : Node
        The internal immutable syntax tree (frozen dataclasses).
    field : str
        The scenario field the text came from; prefixes error messages.
    """

    text: str = dc_field(compare=False)
    symbols_used: frozenset[str]
    tree: Node = dc_field(repr=False)
    field: str = dc_field(default="expression", compare=False)

    # -- helpers
    def _check_env(self, env: Mapping[str, Any]) -> None:
        if not isinstance(env, Mapping):
            raise ExpressionError(f"{self.field}: env must be a mapping from symbol names to values, "
                                  f"received {type(env).__name__}")
        missing = sorted(self.symbols_used.difference(env.keys()))
        if missing:
            raise ExpressionError(
                f"{self.field}: no value given for symbol{'s' if len(missing) > 1 else ''} "
                f"{', '.join(missing)}; the expression {_quote(self.text)} uses "
                f"{', '.join(sorted(self.symbols_used))}; received values for "
                f"{', '.join(sorted(map(str, env.keys()))) or 'nothing'}"
            )

    def to_casadi(self, env: Mapping[str, Any]) -> Any:
        """Translate to a CasADi expression.

        Parameters
        ----------
        env : Mapping[str, casadi.SX | casadi.MX]
            Value of every symbol the expression uses (extra keys are ignored).

        Returns
        -------
        casadi.SX or casadi.MX
            The scalar expression.  ``abs`` maps to ``casadi.fabs``, ``min``/``max``
            to ``casadi.fmin``/``casadi.fmax``, a power with an integer-valued
            exponent to ``x**int``.  An expression without symbols is returned as
            a constant ``MX`` if ``env`` holds any ``MX`` value, else as ``SX``.

        Raises
        ------
        ExpressionError
            If ``env`` lacks a symbol the expression uses.
        """
        self._check_env(env)
        import casadi

        result = _evaluate(self.tree, _CasadiBackend(), env)
        if isinstance(result, (int, float)):
            use_mx = any(isinstance(v, casadi.MX) for v in env.values())
            result = casadi.MX(result) if use_mx else casadi.SX(result)
        return result

    def to_sympy(self, env: Mapping[str, Any]) -> Any:
        """Translate to an exact SymPy expression.

        Parameters
        ----------
        env : Mapping[str, sympy.Expr]
            Value of every symbol the expression uses.  Values must be SymPy
            objects or numbers (never strings: SymPy would parse them).

        Returns
        -------
        sympy.Expr
            Decimal literals become exact ``Rational`` (``0.3 -> 3/10``),
            ``pi``/``e`` become ``sympy.pi``/``sympy.E``, exact exponents become
            ``Integer``/``Rational`` (``x^(1/2) -> sqrt(x)``).  SymPy's own
            conventions apply at special points, e.g. ``atan2(0, 0)`` is ``nan``
            in SymPy but ``0`` in NumPy and CasADi.

        Raises
        ------
        ExpressionError
            If ``env`` lacks a symbol the expression uses or holds a value that is
            neither a SymPy object nor a real number.
        """
        self._check_env(env)
        import numbers

        import sympy

        safe: dict[str, Any] = {}
        for name in self.symbols_used:
            v = env[name]
            if isinstance(v, sympy.Basic):
                safe[name] = v
            elif isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ExpressionError(
                    f"{self.field}: the value of symbol {name!r} must be a SymPy expression or a real number, "
                    f"received {type(v).__name__}"
                )
            elif isinstance(v, numbers.Integral):
                safe[name] = sympy.Integer(int(v))
            elif isinstance(v, Fraction):
                safe[name] = sympy.Rational(v.numerator, v.denominator)
            else:
                safe[name] = sympy.Float(float(v))
        return _evaluate(self.tree, _SympyBackend(), safe)

    def to_numpy(self, env: Mapping[str, Any]) -> float | np.ndarray:
        """Evaluate with NumPy, vectorised over array-valued symbols.

        Parameters
        ----------
        env : Mapping[str, numpy.ndarray | float]
            Value of every symbol the expression uses; arrays broadcast.

        Returns
        -------
        float or numpy.ndarray
            A Python float when every value is a scalar, else an array of the
            broadcast shape.  IEEE semantics (``1/0 -> inf``, ``sqrt(-1) -> nan``,
            with NumPy's usual warnings).

        Raises
        ------
        ExpressionError
            If ``env`` lacks a symbol the expression uses or a value is not real.
        """
        self._check_env(env)
        arrays: dict[str, Any] = {}
        for name in self.symbols_used:
            try:
                arrays[name] = np.asarray(env[name], dtype=float)
            except (TypeError, ValueError) as exc:
                raise ExpressionError(
                    f"{self.field}: the value of symbol {name!r} must be a real number or array, "
                    f"received {type(env[name]).__name__} ({exc})"
                ) from None
        result = _evaluate(self.tree, _NumpyBackend(), arrays)
        if np.ndim(result) == 0:
            return float(result)
        return np.asarray(result)

    def depends_on(self, name: str) -> bool:
        """Whether the symbol ``name`` occurs in the expression.

        Parameters
        ----------
        name : str
            A symbol name.

        Returns
        -------
        bool
        """
        return name in self.symbols_used

    def __str__(self) -> str:
        """Canonical text that parses back to an equal ``Expr``.

        Operators are ``+ - * / ^``; parentheses appear where the tree needs them
        (and around a sign that follows a binary operator, for readability);
        numbers are printed with their exact decimal value.
        """
        return _to_text(self.tree)


def parse(text: str, symbols: Iterable[str], *, field: str = "expression") -> Expr:
    """Parse ``text`` with the restricted expression grammar.

    Nothing in ``text`` is ever executed.  See the module docstring for the
    grammar and its limits.

    Parameters
    ----------
    text : str
        The expression, e.g. ``"0.3*sin(phi*t) + 1.5*sin(0.5*t)"``.
    symbols : Iterable[str]
        The names allowed in this context, e.g. ``{"t"}`` for a leader
        trajectory.  Each must be a plain identifier ``[A-Za-z_][A-Za-z0-9_]*``
        that is neither a function nor a constant name.
    field : str, optional
        Name of the scenario field, used as the prefix of every error message.

    Returns
    -------
    Expr

    Raises
    ------
    ExpressionError
        If ``text`` is not a string or is rejected by the grammar or its limits
        (the message names ``field``, the 1-based column and the token).
    ValueError
        If an entry of ``symbols`` is not a plain identifier or collides with a
        function or constant name.
    TypeError
        If ``symbols`` is a single string or holds non-strings.

    Examples
    --------
    >>> e = parse("0.2*sin(0.5*t)", {"t"}, field="leader.roll")
    >>> sorted(e.symbols_used), str(e)
    (['t'], '0.2*sin(0.5*t)')
    >>> e.to_numpy({"t": 0.0})
    0.0
    """
    if not isinstance(field, str):
        raise TypeError(f"field must be a string, received {type(field).__name__}")
    if isinstance(symbols, (str, bytes)):
        raise TypeError(f"{field}: symbols must be an iterable of names, not a single string ({symbols!r})")
    allowed: set[str] = set()
    for name in symbols:
        if not isinstance(name, str):
            raise TypeError(f"{field}: symbol names must be strings, received {type(name).__name__} {name!r}")
        if not name or name[0] not in _IDENT_START or any(ch not in _IDENT_CHARS for ch in name):
            raise ValueError(
                f"{field}: symbol name {name!r} is not a plain identifier [A-Za-z_][A-Za-z0-9_]*"
            )
        if name in FUNCTIONS or name in CONSTANTS:
            kind = "function" if name in FUNCTIONS else "constant"
            raise ValueError(f"{field}: symbol name {name!r} collides with the {kind} {name!r}; choose another name")
        allowed.add(name)
    if not isinstance(text, str):
        raise ExpressionError(f"{field}: expected an expression string, received {type(text).__name__} {text!r:.60}")
    if len(text) > _MAX_TEXT_LENGTH:
        raise ExpressionError(
            f"{field}: expression too long: the limit is {_MAX_TEXT_LENGTH} characters; received {len(text)}"
        )
    try:
        tree = _Parser(text, frozenset(allowed), field).parse()
    except RecursionError:  # only if the caller's own stack is already nearly exhausted
        raise ExpressionError(
            f"{field}: expression nested too deeply for the remaining Python stack "
            f"(the nesting limit is {_MAX_DEPTH} levels)"
        ) from None
    used: set[str] = set()
    _collect_symbols(tree, used)
    return Expr(text=text, symbols_used=frozenset(used), tree=tree, field=field)
