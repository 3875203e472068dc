"""The evaluation's markdown tables: one number format and one table layout for every row set."""

from __future__ import annotations

import math


def fmt(x, nd: int = 3) -> str:
    """A number with `nd` decimals, or an em dash for None / NaN."""
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def markdown(title: str, columns: list[str], rows: list[list]) -> str:
    """A markdown table: a bold title line, the header, one line per row (cells already formatted)."""
    lines = [title, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])
