"""Dataset statistics in the shape of the paper's Table 1, plus the scan problems found.

:func:`compute_stats` returns plain numbers (JSON-ready); :func:`table1_rows` and friends turn them
into rows for :func:`placecell.console.print_table`. Nothing here prints.

Table 1's quantities per map: N Train, N Val and N′ Val (validation queries before / after
dropping those with no database scan in reach), N Test and N′ Test, C_DB (distinct cells of the
database), C_q Val and C_q Test (distinct cells of *all* validation / test scans, before filtering).

Example::

    >>> from pathlib import Path
    >>> from placecell.data.base import ProblemLog, ScanRecord
    >>> from placecell.places.protocols import make_split
    >>> class Toy:  # any object with .records, .problems and .load works as a dataset
    ...     name, root, problems = "toy", Path("."), ProblemLog()
    ...     records = [
    ...         ScanRecord(f"t{i}", "town", "s0", i, float(i % 5), 0.0, 0.0, Path(f"{i}.bin"))
    ...         for i in range(20)
    ...     ]
    >>> s = compute_stats(Toy(), make_split(Toy.records))
    >>> s["classes_total"], s["maps"]["town"]["n_train"], s["maps"]["town"]["n_val_matched"]
    (5, 18, 2)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from placecell.console import track
from placecell.data.base import ProblemLog, ScanRecord
from placecell.errors import ScanError
from placecell.places.labels import ClassSpace
from placecell.places.protocols import Split

MAX_LISTED_PROBLEMS = 10

COUNT_KEYS = (
    "n_train",
    "n_database",
    "n_val",
    "n_val_matched",
    "n_test",
    "n_test_matched",
    "classes_db",
    "classes_val",
    "classes_test",
)
TABLE1_ROWS = (  # (label, key); the paper's Table 1, top to bottom
    ("N Train", "n_train"),
    ("N Val", "n_val"),
    ("N′ Val", "n_val_matched"),
    ("N Test", "n_test"),
    ("N′ Test", "n_test_matched"),
    ("C_DB", "classes_db"),
    ("C_q Val", "classes_val"),
    ("C_q Test", "classes_test"),
)
_TEST_KEYS = {"n_test", "n_test_matched", "classes_test"}


class DatasetLike(Protocol):
    """What statistics need from a dataset (:class:`placecell.data.Dataset` has it)."""

    records: list[ScanRecord]
    problems: ProblemLog

    def load(self, record: ScanRecord) -> Any: ...


def check_scans(dataset: DatasetLike, records: Sequence[ScanRecord] | None = None) -> ProblemLog:
    """Load every scan so that damaged ones (NaN, empty, truncated) are found and counted.

    Scans the listing already flagged are skipped, so no problem is counted twice.
    """
    records = dataset.records if records is None else records
    flagged = {p.token for p in dataset.problems.problems}
    todo = [r for r in records if r.token not in flagged]
    found = ProblemLog()
    for record in track(todo, "checking scans", unit="scans"):
        try:
            dataset.load(record)
        except ScanError as exc:
            found.add(record, exc)
    return found


def compute_stats(
    dataset: DatasetLike, split: Split, scan_problems: ProblemLog | None = None
) -> dict[str, Any]:
    """Table 1 numbers per map and in total, ratios, and the scan problems (listing + loading)."""
    h = split.cell_size
    maps: dict[str, dict[str, Any]] = {}
    for name in sorted(split.maps):
        ms = split.maps[name]
        counts = {
            "n_train": len(ms.train),
            "n_database": len(ms.database),
            "n_val": len(ms.val),
            "n_val_matched": len(ms.val_matched),
            "n_test": len(ms.test),
            "n_test_matched": len(ms.test_matched),
            "classes_db": _n_cells(ms.database, h),
            "classes_val": _n_cells(ms.val, h),
            "classes_test": _n_cells(ms.test, h),
        }
        maps[name] = counts | _ratios(counts)
    total = {
        k: sum(m[k] for m in maps.values()) for k in COUNT_KEYS
    }  # cells never repeat across maps
    total |= _ratios(total)
    total["classes_per_train_scan"] = _ratio(split.classes.num_classes, total["n_train"])
    problems = ProblemLog(
        list(dataset.problems.problems) + (scan_problems.problems if scan_problems else [])
    )
    return {
        "dataset": getattr(dataset, "name", ""),
        "root": str(getattr(dataset, "root", "")),
        "protocol": split.protocol,
        "split_unit": split.split_unit,
        "holdout_map": split.holdout_map,
        "description": split.description,
        "cell_size": h,
        "classes_total": split.classes.num_classes,
        "maps": maps,
        "total": total,
        "problems": {
            "total": len(problems),
            "by_kind": dict(sorted(problems.counts().items())),
            "checked_scans": scan_problems is not None,
            "listed": [
                {"token": p.token, "path": str(p.path), "problem": p.problem}
                for p in problems.problems[:MAX_LISTED_PROBLEMS]
            ],
        },
    }


def table1_rows(stats: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """Columns and rows of Table 1: one column per map plus the total; test rows of a map
    without test scans are blank, as in the paper."""
    names = list(stats["maps"])
    columns = ["", *names, "total"]
    rows = []
    for label, key in TABLE1_ROWS:
        cells = []
        for m in [*(stats["maps"][n] for n in names), stats["total"]]:
            blank = key in _TEST_KEYS and m["n_test"] == 0
            cells.append(None if blank else m[key])
        rows.append([label, *cells])
    return columns, rows


def ratio_rows(stats: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """The ratios a reader checks first: unmatched query fractions and classes per database scan."""
    names = list(stats["maps"])
    columns = ["", *names, "total"]
    entries = [*(stats["maps"][n] for n in names), stats["total"]]
    rows = [
        ["val queries unmatched (1 − N′/N)", *(m["val_unmatched_fraction"] for m in entries)],
        ["test queries unmatched (1 − N′/N)", *(m["test_unmatched_fraction"] for m in entries)],
        ["classes per database scan (C_DB / N DB)", *(m["classes_per_db_scan"] for m in entries)],
    ]
    return columns, rows


def problem_rows(stats: dict[str, Any]) -> tuple[list[list[Any]], list[list[Any]]]:
    """Counts by kind, and the first few problem files."""
    p = stats["problems"]
    kinds = [[kind, n] for kind, n in p["by_kind"].items()]
    files = [[item["problem"], item["path"]] for item in p["listed"]]
    return kinds, files


def _ratios(c: dict[str, Any]) -> dict[str, float | None]:
    return {
        "val_unmatched_fraction": _ratio(c["n_val"] - c["n_val_matched"], c["n_val"]),
        "test_unmatched_fraction": _ratio(c["n_test"] - c["n_test_matched"], c["n_test"]),
        "classes_per_db_scan": _ratio(c["classes_db"], c["n_database"]),
    }


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def _n_cells(records: Sequence[ScanRecord], cell_size: float) -> int:
    """Distinct cells among ``records`` (all of one map)."""
    return ClassSpace.from_records(records, cell_size).num_classes
