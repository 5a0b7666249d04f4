"""Named layouts of flat vectors: every (drone, field) <-> slice arithmetic lives here.

A :class:`Block` is an ordered list of named fields of fixed sizes (one drone's state, one
drone's parameters, one drone's output signals). A :class:`FormationLayout` stacks N copies
of a block, drone after drone (drone i's block is contiguous), optionally followed by
formation-level fields (the leader, a loop residual). It gives slices, indices, labels such
as ``theta[2].roll`` (drones numbered from 1), and reshapes flat arrays into
``(..., N, size)`` views.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from .errors import ParameterError, ProblemList, real_array

__all__ = ["Segments", "nonzeros", "AXES", "Block", "FormationLayout"]

#: Component names of every 3-vector of the paper (roll, pitch, yaw).
AXES: tuple[str, str, str] = ("roll", "pitch", "yaw")


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_COMPONENT = re.compile(r"[^.\[\]\s]+")


def _component_names(size: int, components: Sequence[str] | None) -> tuple[str, ...]:
    if components is not None:
        return tuple(components)
    if size == 3:
        return AXES
    if size == 1:
        return ("",)
    return tuple(str(k) for k in range(size))


@dataclass(frozen=True)
class Field:
    """One named field of a block."""

    name: str
    size: int
    components: tuple[str, ...]
    doc: str = ""
    unit: str = ""


class Block:
    """An ordered set of named fields forming one drone's vector.

    Parameters
    ----------
    fields : iterable of tuples
        ``(name, size)`` or ``(name, size, doc)`` or ``(name, size, doc, unit)`` or
        ``(name, size, doc, unit, components)``. Names are identifiers, used once; sizes are
        integers >= 1; components are distinct and contain no ``.``, ``[``, ``]`` or spaces, so
        that every label (``name[drone].component``) names one entry.

    Raises
    ------
    ParameterError
        Listing every bad field.
    """

    def __init__(self, fields: Iterable[tuple]):
        out: list[Field] = []
        seen = set()
        p = ProblemList("block")
        for k, spec in enumerate(fields):
            if isinstance(spec, (str, bytes)) or not isinstance(spec, Sequence) or not 2 <= len(spec) <= 5:
                p.add(f"field {k}", "(name, size[, doc[, unit[, components]]])", spec)
                continue
            name, size = spec[0], spec[1]
            doc = spec[2] if len(spec) > 2 else ""
            unit = spec[3] if len(spec) > 3 else ""
            if not (isinstance(name, str) and _NAME.fullmatch(name)):
                p.add(f"field {k} name", "an identifier [A-Za-z_][A-Za-z0-9_]* (labels are name[drone].component)",
                      name)
                continue
            if name in seen:
                p.note(f"field {name!r}: expected each name once, received a duplicate field {name!r}")
                continue
            seen.add(name)
            if isinstance(size, (bool, np.bool_)) or not isinstance(size, (int, np.integer)) or size < 1:
                p.add(f"field {name!r}", "size >= 1 (an integer)", size)
                continue
            size = int(size)
            for what, v in (("doc", doc), ("unit", unit)):
                if not isinstance(v, str):
                    p.add(f"field {name!r} {what}", "a string", v)
            raw = spec[4] if len(spec) > 4 else None
            if raw is not None and (isinstance(raw, str) or not isinstance(raw, Iterable)):
                p.add(f"field {name!r} components", f"{size} component names", raw)
                continue
            comps = _component_names(size, None if raw is None else tuple(raw))
            if len(comps) != size:
                p.note(f"field {name!r}: expected {size} component names, received {len(comps)}")
                continue
            bad = [c for c in comps if not isinstance(c, str) or not _COMPONENT.fullmatch(c)]
            if bad and not (size == 1 and comps == ("",)):
                p.add(f"field {name!r} components", "names without '.', '[', ']' or spaces "
                      "('' only for a size-1 field)", bad)
                continue
            if len(set(comps)) != size:
                p.add(f"field {name!r} components", "distinct names", list(comps))
                continue
            out.append(Field(name, size, comps, doc, unit))
        p.raise_if_any(ParameterError)
        self.fields: tuple[Field, ...] = tuple(out)
        self._offset = {}
        k = 0
        for f in self.fields:
            self._offset[f.name] = k
            k += f.size
        self.size = k

    def __contains__(self, name: str) -> bool:
        return name in self._offset

    def __iter__(self):
        return iter(self.fields)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def field(self, name: str) -> Field:
        self._check(name)
        return next(f for f in self.fields if f.name == name)

    def _check(self, name: str) -> None:
        if name not in self._offset:
            raise KeyError(f"unknown field {name!r}; expected one of {', '.join(self.names)}")

    def slice(self, name: str) -> slice:
        """Slice of field ``name`` inside one block."""
        self._check(name)
        o = self._offset[name]
        return slice(o, o + self.field(name).size)

    def split(self, vec) -> dict:
        """Split a block-sized vector (numpy or CasADi column) into ``{name: part}``."""
        return {f.name: vec[self.slice(f.name)] for f in self.fields}

    def labels(self) -> list[str]:
        out = []
        for f in self.fields:
            out += [f"{f.name}.{c}" if c else f.name for c in f.components]
        return out

    def __eq__(self, other) -> bool:
        return isinstance(other, Block) and self.fields == other.fields

    def __repr__(self) -> str:
        return "Block(" + ", ".join(f"{f.name}[{f.size}]" for f in self.fields) + ")"

    def to_dict(self) -> list:
        return [[f.name, f.size, f.doc, f.unit, list(f.components)] for f in self.fields]

    @classmethod
    def from_dict(cls, spec: list) -> "Block":
        return cls([tuple(s[:4]) + (tuple(s[4]),) for s in spec])


class FormationLayout:
    """N drone blocks, drone after drone, then formation-level fields.

    Parameters
    ----------
    block : Block
        Layout of one drone.
    n : int
        Number of drones.
    shared : Block, optional
        Formation-level fields placed after the N blocks; names distinct from ``block``'s.

    Raises
    ------
    ParameterError
        When ``block`` or ``shared`` is not a :class:`Block`, ``n`` is not an integer >= 1, or
        a shared name repeats a per-drone one.
    """

    def __init__(self, block: Block, n: int, shared: Block | None = None):
        p = ProblemList("formation layout")
        if not isinstance(block, Block):
            p.add("block", "a Block", type(block).__name__)
        if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)) or n < 1:
            p.add("n", "an integer >= 1 (the number of drones)", n)
        if shared is not None and not isinstance(shared, Block):
            p.add("shared", "a Block or None", type(shared).__name__)
        elif shared is not None and isinstance(block, Block):
            both = sorted(set(block.names) & set(shared.names))
            if both:
                p.add("shared", "field names distinct from the per-drone ones", both)
        p.raise_if_any(ParameterError)
        self.block = block
        self.n = int(n)
        self.shared = shared if shared is not None else Block([])
        self.size = self.block.size * self.n + self.shared.size

    def _drone(self, drone: int) -> int:
        if isinstance(drone, bool) or not isinstance(drone, (int, np.integer)) or not (1 <= drone <= self.n):
            raise IndexError(f"drone number: expected an integer between 1 and {self.n}, received {drone!r}")
        return drone - 1

    def slice(self, drone: int | None, name: str) -> slice:
        """Slice of ``name`` for ``drone`` (1-based), or of a shared field when ``drone`` is None."""
        if drone is None:
            s = self.shared.slice(name)
            base = self.block.size * self.n
            return slice(base + s.start, base + s.stop)
        i = self._drone(drone)
        s = self.block.slice(name)
        base = i * self.block.size
        return slice(base + s.start, base + s.stop)

    def index(self, drone: int | None, name: str, component: int | str = 0) -> int:
        """Flat index of one component (by position or name such as ``'yaw'``)."""
        f = self.shared.field(name) if drone is None else self.block.field(name)
        if isinstance(component, str):
            if component not in f.components:
                raise KeyError(f"field {name!r} has components {f.components}, received {component!r}")
            component = f.components.index(component)
        if not 0 <= component < f.size:
            raise IndexError(f"field {name!r} has {f.size} components, received index {component}")
        return self.slice(drone, name).start + component

    def _check_name(self, name: str) -> None:
        if name not in self.block and name not in self.shared:
            names = ", ".join(self.block.names)
            if self.shared.names:
                names += " (per drone) or " + ", ".join(self.shared.names) + " (shared)"
            raise KeyError(f"unknown field {name!r}; expected one of {names}")

    def indices(self, name: str) -> np.ndarray:
        """Flat indices of a per-drone field for all drones, shape (N, size)."""
        s = self.block.slice(name)
        base = np.arange(self.n)[:, None] * self.block.size
        return base + np.arange(s.start, s.stop)[None, :]

    def get(self, data: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of every drone from a flat array ``(..., size)`` -> ``(..., N, field size)``.

        Shared fields return ``(..., field size)``.
        """
        data = np.asarray(data)
        if data.shape[-1] != self.size:
            raise ValueError(f"expected arrays whose last axis has length {self.size}, received shape {data.shape}")
        self._check_name(name)
        if name in self.block:
            return data[..., self.indices(name)]
        return data[..., self.slice(None, name)]

    def labels(self) -> list[str]:
        """One label per flat entry: ``theta[2].roll``, ``residual``…"""
        out = []
        for i in range(1, self.n + 1):
            for f in self.block.fields:
                out += [f"{f.name}[{i}].{c}" if c else f"{f.name}[{i}]" for c in f.components]
        for f in self.shared.fields:
            out += [f"{f.name}.{c}" if c else f.name for c in f.components]
        return out

    def locate(self, flat: int) -> tuple[int, str, str]:
        """``(drone, field, component)`` of a per-drone flat index (drone 1-based), e.g. ``(2, "omega", "roll")``."""
        drone, k = divmod(int(flat), self.block.size)
        if not 0 <= drone < self.n:
            raise IndexError(f"flat index: expected one of the {self.n} drone blocks (0 to "
                             f"{self.block.size * self.n - 1}), received {flat}")
        for f in self.block.fields:
            o = self.block.slice(f.name).start
            if o <= k < o + f.size:
                return drone + 1, f.name, f.components[k - o]
        raise AssertionError("unreachable: the fields cover the block")  # pragma: no cover

    def label_index(self, label: str) -> int:
        """Inverse of :meth:`labels`."""
        try:
            return self._label_map[label]
        except AttributeError:
            self._label_map = {lab: k for k, lab in enumerate(self.labels())}
            return self.label_index(label)
        except KeyError:
            labels = self.labels()
            hint = f"labels look like {labels[0]!r}" if labels else "this layout has no entries"
            raise KeyError(f"unknown signal label {label!r}; {hint}") from None

    def pack(self, values: dict[str, np.ndarray], fill: float = 0.0) -> np.ndarray:
        """Build a flat vector from ``{field: array (N, size)}`` (per-drone) or ``(size,)`` (shared)."""
        out = np.full(self.size, fill, dtype=float)
        for name, v in values.items():
            self._check_name(name)
            arr, why = real_array(v)
            if arr is None:
                raise ParameterError(f"field {name!r}: expected an array of numbers, {why}, received {v!r:.200}")
            v = arr
            if name in self.block:
                shape, where = (self.n, self.block.field(name).size), self.indices(name)
            else:
                shape, where = (self.shared.field(name).size,), self.slice(None, name)
            try:
                out[where] = np.broadcast_to(v, shape)
            except ValueError:
                raise ValueError(f"field {name!r}: expected an array of shape {shape} (or one that broadcasts "
                                 f"to it), received shape {v.shape}") from None
        return out

    def to_dict(self) -> dict:
        return {"n": self.n, "block": self.block.to_dict(), "shared": self.shared.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "FormationLayout":
        return cls(Block.from_dict(d["block"]), d["n"], Block.from_dict(d["shared"]))

    def __eq__(self, other) -> bool:
        return (isinstance(other, FormationLayout) and self.block == other.block
                and self.n == other.n and self.shared == other.shared)

    def __repr__(self) -> str:
        return f"FormationLayout(n={self.n}, block={self.block!r}, shared={self.shared!r})"


def nonzeros(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of ``mask``'s nonzeros in CasADi's column-major order.

    The order in which a sparse CasADi matrix of that sparsity stores its nonzeros: vectors
    of per-edge values (time-varying weights) are laid out in it.
    """
    r, c = np.nonzero(mask)
    order = np.lexsort((r, c))
    return r[order], c[order]


class Segments:
    """Named consecutive pieces of one flat vector, sizes >= 0 (a piece may be empty).

    The carried vectors of the simulator (``z = [x; agg; k; mem]``) are laid out by one of
    these, so that no offset is computed by hand.

    Parameters
    ----------
    parts : iterable of (name, size)

    Examples
    --------
    >>> z = Segments([("x", 4), ("k", 1), ("mem", 0)])
    >>> z.slice("k"), z.size
    (slice(4, 5, None), 5)
    """

    def __init__(self, parts: Iterable[tuple[str, int]]):
        self._slices: dict[str, slice] = {}
        o = 0
        for name, size in parts:
            if name in self._slices or int(size) < 0:
                raise ParameterError(f"segments: expected distinct names and sizes >= 0, received {name!r} ({size})")
            self._slices[name] = slice(o, o + int(size))
            o += int(size)
        self.size = o

    def slice(self, name: str) -> slice:
        return self._slices[name]

    def span(self, first: str, last: str) -> slice:
        """From the start of ``first`` to the end of ``last`` (consecutive pieces as one slice)."""
        return slice(self._slices[first].start, self._slices[last].stop)

    def length(self, name: str) -> int:
        s = self._slices[name]
        return s.stop - s.start

    def split(self, vec) -> dict:
        """``{name: vec[slice]}`` (numpy or CasADi; a one-entry piece stays a vector)."""
        return {name: vec[s] for name, s in self._slices.items()}
