"""The one markdown-table writer and number formatter behind every ``.md`` file placecell writes.

Reports differ in what they show, not in how a table is spelt: a header row, an alignment row,
one line per row with ``|`` inside cells escaped, and numbers printed the same way everywhere
(three decimals for floats, thousands separators for integers, a dash where there is no value).

>>> print("\\n".join(markdown_table(["map", "R@1", "queries"], [["boston", 0.4012, 1210]],
...                                  align="lrr")))
| map | R@1 | queries |
|---|---:|---:|
| boston | 0.401 | 1,210 |
>>> fmt(None), fmt(0.5), fmt(12345), fmt(float("nan"))
('–', '0.500', '12,345', '–')
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

MISSING = "–"


def fmt(v: Any, *, missing: str = MISSING, digits: int = 3, thousands: bool = True) -> str:
    """One cell's text: floats to ``digits`` decimals, ints with separators, None/NaN as
    ``missing``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return missing
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    if isinstance(v, int):
        return f"{v:,}" if thousands else str(v)
    return str(v)


def markdown_table(
    columns: Sequence[str],
    rows: Iterable[Sequence[Any]],
    *,
    align: str | Sequence[str] | Callable[[str], str] | None = None,
    cell: Callable[[Any], str] = fmt,
    escape: bool = True,
) -> list[str]:
    """The lines of one markdown table.

    ``align`` is one ``l``/``r`` per column (a string or a sequence), a function of the column
    name, or None for the plain ``---`` everywhere. ``cell`` turns a value into text (default
    :func:`fmt`); pipes in the text are escaped unless ``escape`` is False.
    """
    if align is None:
        marks = ["---"] * len(columns)
    else:
        codes = [align(c) for c in columns] if callable(align) else list(align)
        if len(codes) != len(columns):
            raise ValueError(f"align gives {len(codes)} codes for {len(columns)} columns")
        marks = ["---:" if a == "r" else "---" for a in codes]
    header = "|" + "|".join(f" {c} " if c else " " for c in columns) + "|"  # "| |" when blank
    out = [header, "|" + "|".join(marks) + "|"]
    for row in rows:
        texts = [cell(v) for v in row]
        if escape:
            texts = [t.replace("|", "\\|") for t in texts]
        out.append("| " + " | ".join(texts) + " |")
    return out


PAPER_MAP_ORDER = (
    "boston-seaport",
    "singapore-onenorth",
    "singapore-queenstown",
    "singapore-hollandvillage",
)


def map_order(name: str) -> tuple[int, str]:
    """Sort key: the paper's column order for the nuScenes maps, then any other map by name."""
    return (PAPER_MAP_ORDER.index(name) if name in PAPER_MAP_ORDER else len(PAPER_MAP_ORDER), name)


def plain(v: Any) -> str:
    """:func:`fmt` for the study tables: an empty cell for no value, integers without separators."""
    return fmt(v, missing="", thousands=False)


def duration(seconds: float | None) -> str | None:
    """45 s, 12.5 min, 6.1 h."""
    if seconds is None:
        return None
    if seconds < 120:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.1f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def millions(n: int | None) -> str | None:
    """Parameter counts as the paper writes them: 10.3M, 0.36M (and 52.1k for tiny models)."""
    if n is None:
        return None
    if n >= 1e6:
        return f"{n / 1e6:.1f}M"
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}k" if n >= 1e3 else str(n)
