"""The paper's inline LaTeX as readable Unicode text, offline (no MathJax, no CDN).

The report quotes the paper verbatim, and the paper writes its mathematics as ``$...$`` and
``$$...$$``. A browser shows that as raw TeX (and Markdown turns its ``_`` into italics), so
:func:`to_text` converts the subset the paper uses: Greek letters, accents (``\\tilde``,
``\\dot``, ``\\hat``, ``\\overline``, ``\\underline`` as combining marks), sub- and superscripts
(Unicode sub/superscript letters where every character has one, else ``_x`` / ``^(...)``),
``\\frac``, ``\\sqrt``, ``\\|..\\|``, ``\\mathcal``, ``\\mathbb``, ``\\text``, ``\\operatorname``,
``\\left``/``\\right``, relations and operators, and the ``cases`` / ``bmatrix`` environments.
An unknown command raises :class:`ValueError` naming it (so a new quote cannot silently keep
its backslashes); the tests convert every quote the report uses and the whole paper.
"""
from __future__ import annotations

import re
import unicodedata

__all__ = ["to_text", "math_to_text"]

GREEK = {
    "alpha": "α", "beta": "β", "gamma": "γ", "delta": "δ", "epsilon": "ε", "varepsilon": "ε", "zeta": "ζ",
    "eta": "η", "theta": "θ", "vartheta": "ϑ", "iota": "ι", "kappa": "κ", "lambda": "λ", "mu": "μ", "nu": "ν",
    "xi": "ξ", "pi": "π", "rho": "ρ", "sigma": "σ", "tau": "τ", "upsilon": "υ", "phi": "ϕ", "varphi": "φ",
    "chi": "χ", "psi": "ψ", "omega": "ω",
    "Gamma": "Γ", "Delta": "Δ", "Theta": "Θ", "Lambda": "Λ", "Xi": "Ξ", "Pi": "Π", "Sigma": "Σ",
    "Upsilon": "Υ", "Phi": "Φ", "Psi": "Ψ", "Omega": "Ω",
}
SYMBOLS = {
    "leq": "≤", "le": "≤", "geq": "≥", "ge": "≥", "neq": "≠", "approx": "≈", "in": "∈", "notin": "∉",
    "subseteq": "⊆", "subset": "⊂", "otimes": "⊗", "times": "×", "cdot": "·", "pm": "±", "to": "→",
    "rightarrow": "→", "leftarrow": "←", "infty": "∞", "sum": "Σ", "prod": "Π", "int": "∫", "partial": "∂",
    "nabla": "∇", "forall": "∀", "exists": "∃", "ldots": "…", "cdots": "⋯", "dots": "…",
    "|": "‖", "{": "{", "}": "}", "%": "%", "&": "&", "#": "#", "_": "_", "$": "$",
    ",": " ", ";": " ", ":": " ", "!": "", " ": " ", "quad": "  ", "qquad": "  ",
    "lim": "lim", "min": "min", "max": "max", "sup": "sup", "inf": "inf", "sin": "sin", "cos": "cos",
    "tan": "tan", "exp": "exp", "log": "log", "ln": "ln", "det": "det", "sgn": "sgn",
    "langle": "⟨", "rangle": "⟩", "lfloor": "⌊", "rfloor": "⌋",
}
ACCENTS = {"tilde": "\u0303", "widetilde": "\u0303", "dot": "\u0307", "ddot": "\u0308", "hat": "\u0302",
           "widehat": "\u0302", "bar": "\u0304", "overline": "\u0305", "underline": "\u0332", "vec": "\u20d7"}
TEXT = ("text", "operatorname", "mathrm", "textrm", "mathit", "mathbf", "boldsymbol", "textbf", "mbox")
SUB = dict(zip("0123456789+-–=()aehijklmnoprstuvxβγρφχ", "₀₁₂₃₄₅₆₇₈₉₊₋₋₌₍₎ₐₑₕᵢⱼₖₗₘₙₒₚᵣₛₜᵤᵥₓᵦᵧᵨᵩᵪ"))
SUP = dict(zip("0123456789+-–=()ABDEGHIJKLMNOPRTUVWabcdefghijklmnoprstuvwxyz",
               "⁰¹²³⁴⁵⁶⁷⁸⁹⁺⁻⁻⁼⁽⁾ᴬᴮᴰᴱᴳᴴᴵᴶᴷᴸᴹᴺᴼᴾᴿᵀᵁⱽᵂᵃᵇᶜᵈᵉᶠᵍʰⁱʲᵏˡᵐⁿᵒᵖʳˢᵗᵘᵛʷˣʸᶻ"))
SCRIPT = {"B": "ℬ", "E": "ℰ", "F": "ℱ", "H": "ℋ", "I": "ℐ", "L": "ℒ", "M": "ℳ", "R": "ℛ",
          "e": "ℯ", "g": "ℊ", "o": "ℴ"}
BLACKBOARD = {"C": "ℂ", "H": "ℍ", "N": "ℕ", "P": "ℙ", "Q": "ℚ", "R": "ℝ", "Z": "ℤ"}
ENVIRONMENTS = {"cases": ("{ ", "", "  ", "; "), "bmatrix": ("[", "]", ", ", "; "),
                "pmatrix": ("(", ")", ", ", "; "), "matrix": ("", "", ", ", "; "),
                "aligned": ("", "", "", "; "), "array": ("", "", ", ", "; ")}

_TOKEN = re.compile(r"\\([A-Za-z]+)|\\(.)|(\s+)|(.)", re.S)


def _script_letter(c: str) -> str:
    if c in SCRIPT:
        return SCRIPT[c]
    if "A" <= c <= "Z":
        return chr(0x1D49C + ord(c) - ord("A"))
    if "a" <= c <= "z":
        return chr(0x1D4B6 + ord(c) - ord("a"))
    return c


class _Parser:
    def __init__(self, tex: str):
        self.tokens = []
        for m in _TOKEN.finditer(tex):
            name, sym, space, char = m.groups()
            if name is not None:
                self.tokens.append(("cmd", name))
            elif sym is not None:
                self.tokens.append(("cmd", sym))
            elif space is not None:
                self.tokens.append(("space", " "))
            else:
                self.tokens.append(("char", char))
        self.i = 0
        self.tex = tex

    def peek(self):
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self):
        tok = self.peek()
        self.i += 1
        return tok

    def skip_space(self):
        while self.peek() is not None and self.peek()[0] == "space":
            self.i += 1

    def sequence(self, until=None, env=None) -> str:
        """Render atoms until ``}`` (``until="}"``), ``\\end`` (env) or the end."""
        out = []
        while True:
            tok = self.peek()
            if tok is None:
                if until is not None or env is not None:
                    closing = "'}'" if until is not None else "\\end"
                    raise ValueError(f"LaTeX {self.tex!r}: expected a closing {closing}, received the end")
                break
            kind, val = tok
            if until is not None and tok == ("char", until):
                self.i += 1
                break
            if env is not None and tok == ("cmd", "end"):
                self.i += 1
                self._group_raw()
                break
            if kind == "char" and val in "^_":
                self.i += 1
                self.skip_space()
                out.append(_script(self.atom(), SUP if val == "^" else SUB, val))
                continue
            if env is not None and tok == ("char", "&"):
                self.i += 1
                out.append(env[2])
                continue
            if env is not None and tok == ("cmd", "\\"):
                self.i += 1
                out.append(env[3])
                continue
            out.append(self.atom())
        return "".join(out)

    def _group_raw(self) -> str:
        """The text of a ``{...}`` group, unparsed (\\text, \\begin)."""
        self.skip_space()
        if self.peek() != ("char", "{"):
            tok = self.take()
            return "" if tok is None else tok[1]
        self.i += 1
        depth, out = 1, []
        while True:
            tok = self.take()
            if tok is None:
                raise ValueError(f"LaTeX {self.tex!r}: expected '}}', received the end")
            if tok == ("char", "{"):
                depth += 1
            elif tok == ("char", "}"):
                depth -= 1
                if depth == 0:
                    return "".join(out)
            out.append(tok[1] if tok[0] != "cmd" else SYMBOLS.get(tok[1], tok[1]))

    def atom(self) -> str:
        tok = self.take()
        if tok is None:
            raise ValueError(f"LaTeX {self.tex!r}: expected an argument, received the end")
        kind, val = tok
        if kind == "space":
            return " "
        if kind == "char":
            if val == "{":
                return self.sequence(until="}")
            if val == "}":
                raise ValueError(f"LaTeX {self.tex!r}: unbalanced '}}'")
            if val == "~":
                return " "
            return val
        return self.command(val)

    def command(self, name: str) -> str:
        if name in GREEK:
            return GREEK[name]
        if name in ACCENTS:
            self.skip_space()
            return _accent(self.atom(), ACCENTS[name], every=name in ("overline", "underline"))
        if name in TEXT:
            return self._group_raw()
        if name == "mathcal" or name == "mathscr":
            self.skip_space()
            return "".join(_script_letter(c) for c in self.atom())
        if name == "mathbb":
            self.skip_space()
            return "".join(BLACKBOARD.get(c, c) for c in self.atom())
        if name == "frac":
            self.skip_space()
            num = self.atom().strip()
            self.skip_space()
            den = self.atom().strip()
            return f"{_wrap(num)}/{_wrap(den)}"
        if name == "sqrt":
            self.skip_space()
            arg = self.atom().strip()
            return "√" + _wrap(arg)
        if name in ("left", "right", "big", "Big", "bigg", "Bigg", "bigl", "bigr", "Bigl", "Bigr"):
            self.skip_space()
            tok = self.take()
            if tok is None:
                raise ValueError(f"LaTeX {self.tex!r}: expected a delimiter after \\{name}, received the end")
            if tok == ("char", "."):
                return ""
            return SYMBOLS.get(tok[1], tok[1]) if tok[0] == "cmd" else tok[1]
        if name == "begin":
            env = self._group_raw().strip()
            if env not in ENVIRONMENTS:
                raise ValueError(f"LaTeX {self.tex!r}: expected an environment of {sorted(ENVIRONMENTS)}, "
                                 f"received {env!r}")
            opening, closing, col, row = ENVIRONMENTS[env]
            body = self.sequence(env=ENVIRONMENTS[env]).strip().rstrip(";").strip()
            return f"{opening}{body}{closing}"
        if name in SYMBOLS:
            return SYMBOLS[name]
        raise ValueError(f"LaTeX {self.tex!r}: expected a command this converter knows, received \\{name}")


def _wrap(text: str) -> str:
    """``text`` in parentheses when it is more than one symbol (for / and √)."""
    if all(c.isalnum() or unicodedata.combining(c) for c in text):
        return text
    head = text.find("(")
    if head >= 0 and text.endswith(")") and not any(c.isspace() or c in "()" for c in text[:head]) \
            and _closing(text, head) == len(text) - 1:
        return text                          # already one group: (a + b), √(x), σ̲(M)
    return f"({text})"


def _closing(text: str, start: int) -> int:
    """Index of the parenthesis closing the one at ``start`` (-1 when unbalanced)."""
    depth = 0
    for k in range(start, len(text)):
        depth += {"(": 1, ")": -1}.get(text[k], 0)
        if depth == 0:
            return k
    return -1


def _accent(text: str, mark: str, every: bool) -> str:
    """Combining ``mark`` on the last letter of ``text`` (on every character for over/underlines)."""
    if not text:
        return mark
    if every:
        return "".join(c if unicodedata.combining(c) else c + mark for c in text)
    return text + mark                   # after any marks already there: \dot{\tilde{E}} is E, tilde, dot


def _script(text: str, table: dict, sign: str) -> str:
    """A sub/superscript: Unicode characters when every character has one, else ``_x`` / ``^(x y)``."""
    compact = "".join(text.split())
    if compact and all(c in table for c in compact):
        return "".join(table[c] for c in compact)
    if len(compact) <= 1 or all(c.isalnum() or unicodedata.combining(c) for c in compact):
        return sign + compact
    return f"{sign}({compact})"


def math_to_text(tex: str) -> str:
    """One formula (the text between ``$`` signs) as Unicode text."""
    out = _Parser(tex).sequence()
    return unicodedata.normalize("NFC", re.sub(r"[ \t]{2,}", " ", out).strip())


_MATH = re.compile(r"\$\$(.+?)\$\$|\$(.+?)\$", re.S)


def to_text(text: str, *, strict: bool = True) -> str:
    """``text`` with every ``$...$`` and ``$$...$$`` replaced by :func:`math_to_text` of its contents.

    ``strict=False`` leaves a formula it cannot convert as it was (text written by others).

    >>> to_text(r"errors $\\tilde{D}_i$ reaching zero")
    'errors D̃ᵢ reaching zero'
    """
    def one(m):
        try:
            return math_to_text(m.group(1) if m.group(1) is not None else m.group(2))
        except ValueError:
            if strict:
                raise
            return m.group(0)

    return _MATH.sub(one, text)
