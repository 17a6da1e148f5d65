"""The one place that talks to the terminal: progress bars, tables and messages.

The core never prints. Long loops wrap their iterable in :func:`track`; results are shown with
:func:`print_table`. Progress goes to stderr so that ``--json`` output on stdout stays clean.
Set ``PLACECELL_QUIET=1`` to silence progress (tests do).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    Task,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table
from rich.text import Text

from placecell.tables import fmt

T = TypeVar("T")
SHORT_LABEL = 16  # text columns no wider than this keep their lines where the table has room


def _console(stderr: bool = False) -> Console:
    """A console; when output is not a terminal (CI logs, files) tables get 160 columns, not 80."""
    c = Console(stderr=stderr)
    return c if c.is_terminal or "COLUMNS" in os.environ else Console(stderr=stderr, width=160)


console = _console()  # results (stdout)
err_console = _console(stderr=True)  # progress and messages (stderr)


def quiet() -> bool:
    return os.environ.get("PLACECELL_QUIET", "") not in ("", "0")


class RateColumn(ProgressColumn):
    """Items per second, with the unit the caller names (scans/s, samples/s, ...)."""

    def __init__(self, unit: str) -> None:
        super().__init__()
        self.unit = unit

    def render(self, task: Task) -> Text:
        speed = task.finished_speed or task.speed
        if speed is None:
            return Text(f"-- {self.unit}/s", style="progress.data.speed")
        return Text(f"{speed:,.1f} {self.unit}/s", style="progress.data.speed")


def make_progress(unit: str = "it") -> Progress:
    """A rich progress bar with count, rate, elapsed time and ETA."""
    return Progress(
        TextColumn("[bold blue]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        RateColumn(unit),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[postfix]}"),
        console=err_console,
        disable=quiet(),
        transient=False,
    )


def track(
    items: Iterable[T], description: str, total: int | None = None, unit: str = "it"
) -> Iterator[T]:
    """Iterate with a progress bar (rate and ETA)."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    with make_progress(unit) as progress:
        task = progress.add_task(description, total=total, postfix="")
        for item in items:
            yield item
            progress.advance(task)


def print_table(
    title: str, columns: Sequence[str], rows: Iterable[Sequence[Any]], caption: str | None = None
) -> None:
    """Print a rich table to stdout; numbers are right-aligned, and short labels ("paper R@1 2 m")
    keep their line when a wide table squeezes its columns."""
    table = Table(title=title, caption=caption, show_lines=False)
    rows = [list(r) for r in rows]
    texts = [[fmt(v) for v in r] for r in rows]
    numeric = [
        bool(rows) and all(isinstance(r[i], (int, float)) for r in rows if r[i] is not None)
        for i in range(len(columns))
    ]
    widest = [max((len(t[i]) for t in texts), default=0) for i in range(len(columns))]
    labels = [0 if num or w > SHORT_LABEL else w for num, w in zip(numeric, widest)]
    unbroken = sum(w if num else label for num, w, label in zip(numeric, widest, labels))
    if unbroken + 3 * len(columns) + 1 > console.width:  # no room: let rich wrap the labels
        labels = [0] * len(columns)
    for col, num, label in zip(columns, numeric, labels):
        table.add_column(col, justify="right" if num else "left", min_width=label or None)
    for t in texts:
        table.add_row(*t)
    console.print(table)


def info(message: str) -> None:
    """A one-line status message on stderr."""
    if not quiet():
        err_console.print(message)


def warn(message: str) -> None:
    err_console.print(f"[yellow]warning:[/yellow] {message}")
