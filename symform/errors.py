"""Domain exceptions of symform.

Every exception subclasses a built-in (``ValueError``, ``TypeError``,
``RuntimeError``) so that callers who do not know symform can still catch it.
Messages say what was expected and what was received; validators gather every
problem before raising (see :class:`ProblemList`).
"""
from __future__ import annotations


class SymformError(Exception):
    """Base class of every symform exception."""


class GraphError(SymformError, ValueError):
    """An invalid communication topology (shape, weights, Assumption 4)."""


class ParameterError(SymformError, ValueError):
    """An invalid physical parameter, gain, or option."""


class ScenarioError(SymformError, ValueError):
    """An invalid scenario file or scenario field."""


class ExpressionError(SymformError, ValueError):
    """An expression string that the restricted grammar rejects."""


class AlgebraicLoopError(SymformError, ValueError):
    """The neighbour-acceleration coupling cannot be resolved exactly."""


class IntegrationError(SymformError, RuntimeError):
    """A simulation that failed (integrator error, NaN, divergence).

    ``result`` holds what was computed up to the failure, when anything was.
    """

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


class ResultFileError(SymformError, ValueError):
    """A saved result that cannot be read back."""


class ProblemList:
    """Collect validation problems, then raise them together.

    Examples
    --------
    >>> p = ProblemList("drone parameters")
    >>> p.add("J", "positive finite numbers", [0.0, 1.0, 1.0])
    >>> p.raise_if_any(ParameterError)
    Traceback (most recent call last):
    ...
    symform.errors.ParameterError: invalid drone parameters (1 problem):
      - J: expected positive finite numbers, received [0.0, 1.0, 1.0]
    """

    def __init__(self, what: str):
        self.what = what
        self.items: list[str] = []

    def add(self, field: str, expected: str, received: object) -> None:
        self.items.append(f"{field}: expected {expected}, received {received!r}")

    def note(self, message: str) -> None:
        self.items.append(message)

    def __bool__(self) -> bool:
        return bool(self.items)

    def raise_if_any(self, cls: type[SymformError] = ParameterError) -> None:
        if self.items:
            n = len(self.items)
            lines = "\n".join(f"  - {m}" for m in self.items)
            raise cls(f"invalid {self.what} ({n} problem{'s' if n != 1 else ''}):\n{lines}")
