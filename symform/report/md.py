"""How every report writes Markdown: table cells, rows, tables and quotes of the paper (one place).

A ``|`` inside a table cell that is not escaped ends the cell, and Python-Markdown then renders
the whole table as a paragraph of raw pipes (``|D̃|`` in a header did that): every table row of
every report goes through :func:`row` / :func:`table`, which escape it as ``\\|`` (GitHub's
rule; :mod:`symform.report.html` removes the backslash inside code spans, where
Python-Markdown would show it). Quotes of the paper go through :func:`quote`: its LaTeX
becomes Unicode text (:mod:`symform.report.latex`) and characters Markdown would read as
emphasis or HTML are escaped.
"""
from __future__ import annotations

import re
from typing import Iterable, Sequence

from .latex import to_text

__all__ = ["cell", "row", "rule", "table", "quote", "inline"]


def cell(value) -> str:
    """``value`` as the text of one table cell: ``|`` escaped, line breaks as spaces."""
    text = " ".join(str(value).split("\n"))
    return re.sub(r"(?<!\\)\|", r"\\|", text)


def row(cells: Iterable) -> str:
    """One table row ``| a | b |`` with every cell escaped by :func:`cell`."""
    return "| " + " | ".join(cell(c) for c in cells) + " |"


def rule(n: int) -> str:
    """The header rule of a table of ``n`` columns."""
    return "|" + "---|" * n


def table(header: Sequence, rows: Iterable[Sequence]) -> list[str]:
    """A whole table as Markdown lines (header, rule, rows); every row has the header's width.

    Raises
    ------
    ValueError
        A row whose number of cells differs from the header's (it would shift every column).
    """
    out = [row(header), rule(len(header))]
    for k, r in enumerate(rows):
        r = list(r)
        if len(r) != len(header):
            raise ValueError(f"table row {k}: expected {len(header)} cells as in the header, received {len(r)}")
        out.append(row(r))
    return out


def inline(text: str) -> str:
    """Plain text safe inside Markdown: ``*``, emphasis-like ``_`` and tag-like ``<`` escaped."""
    text = text.replace("*", r"\*")
    text = re.sub(r"(?<!\w)_|_(?!\w)", r"\\_", text)           # intraword a_ij stays as it is
    return re.sub(r"<(?=[A-Za-z/!?])", "&lt;", text)


def quote(text: str) -> str:
    """A sentence of the paper for a report: LaTeX as Unicode, whitespace collapsed, Markdown-safe."""
    return inline(" ".join(to_text(text).split()))
