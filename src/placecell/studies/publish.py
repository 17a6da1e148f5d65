"""``--publish DIR``: copy a study's table and plots to where its docs page includes them.

A study writes ``<study>.md`` and its PNGs into its own folder. The docs site includes the same
table from ``docs/results/<study>-<world>/`` (pymdownx.snippets), so publishing is a copy, not a
retyping: the page shows exactly what the command wrote. Headings move down two levels so that
the table nests under the page's own sections, and every file is written atomically. The table's
own picture lines are left out: a relative link in an included file resolves against the page
that includes it, not against the table's folder, so the page places the plots itself.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from placecell.errors import DataError
from placecell.runs import atomic_write_bytes, atomic_write_text

HEADING = re.compile(r"^(#{1,4}) ", re.MULTILINE)
LOCAL_PICTURE = re.compile(r"^!\[[^\]]*\]\((?![a-z]+:|/)[^)/]+\)\n(\n)?", re.MULTILINE)


def nest_headings(markdown: str, levels: int = 2) -> str:
    """``markdown`` with every ATX heading ``levels`` deeper (``#`` → ``###``)."""
    return HEADING.sub(lambda m: "#" * (len(m.group(1)) + levels) + " ", markdown)


def without_local_pictures(markdown: str) -> str:
    """``markdown`` without its lines that only show a picture from its own folder."""
    return LOCAL_PICTURE.sub("", markdown)


def publish(out: Path, names: Sequence[str], dest: Path) -> list[Path]:
    """Copy ``names`` from the study folder ``out`` into ``dest``; returns the files written."""
    written = []
    for name in names:
        src = Path(out) / name
        if not src.is_file():
            raise DataError(
                src, "the study did not write this file", "run the study to its end first"
            )
        target = Path(dest) / name
        if src.suffix == ".md":
            text = src.read_text(encoding="utf-8")
            atomic_write_text(target, nest_headings(without_local_pictures(text)))
        else:
            atomic_write_bytes(target, src.read_bytes())
        written.append(target)
    return written
