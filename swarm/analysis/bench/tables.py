"""Plain-text tables of the bench's figures."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def figure_text(v: Any, spec: str = ".1f") -> str:
    """A figure of a table: `spec`-formatted, a text as it is, `n/a` when missing."""
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    return format(v, spec)


def text_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """Columns right-aligned except the first."""
    all_rows = [list(head), *[list(r) for r in rows]]
    widths = [max(len(r[i]) for r in all_rows) for i in range(len(head))]
    lines = []
    for n, r in enumerate(all_rows):
        cells = [c.ljust(w) if i == 0 else c.rjust(w)
                 for i, (c, w) in enumerate(zip(r, widths, strict=True))]
        lines.append("  ".join(cells).rstrip())
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)
