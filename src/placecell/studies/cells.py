"""The cell-size study: the classification objective trained with grid cell size h and
neighbour-mask radius r.

The paper fixes h = 1 m and masks the 8 neighbouring cells (r = 1) and leaves the choice open
("the effect of the choice of the cell size … was not studied"); CosPlace uses 10 m cells. Each
(h, r) is one run of :func:`placecell.training.loop.train` (``data.cell_size=h``,
``loss.neighbour_radius=r``) in the study folder, evaluated once on its ``last.pt``; the grid
machinery (resume, failures, a table rewritten after each run) is :mod:`placecell.studies.sweep`'s.

Why a second scoring: the paper's Recall measures the distance from the retrieved scan's *cell
centre* (φ⁻¹), which is up to h/√2 from the scan itself (7.1 m at h = 10 m), and keeps only
the queries whose cell holds a training scan — a set that grows with h. Neither is comparable
across h. The table's main columns therefore use the **exact pose** of the retrieved scan and,
at radius R, **the queries that have a database scan within R** (exact pose): the database is
the training scans, which the time split picks independently of h, so these are the same
queries for every run. Recall@1 % uses 1 % of the map's database (1 % of the classes would
shrink with h). The paper's numbers (cell centre, matched queries at h) stand beside them.
Every number is recomputed from each run's ``eval-last/retrievals.csv``.

Example::

    points = plan([0.5, 1, 2, 5, 10], [0, 1, 2], grid="cross", centre=(1.0, 1))   # 7 runs
    result = run_cells(
        "lite", "worlds/small", points, Path("runs/cells"), ["train.epochs=1"]
    )
    columns, rows = table(result)
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from placecell import __version__
from placecell.config import Config, load_config
from placecell.errors import ConfigError, DataError
from placecell.evaluation import metrics as M
from placecell.evaluation.retrievals_csv import read_csv
from placecell.evaluation.schema import (
    ALL,
    RECALL_1,
    pooled,
    radius_key,
    read_evaluation,
    recall_key,
)
from placecell.studies import provenance
from placecell.studies.cells_report import write_cells
from placecell.studies.runner import EVAL_FOLDER, REDO_HINT, read_json
from placecell.studies.sweep import point_configs, point_entry, run_grid
from placecell.tables import map_order
from placecell.training.logbook import read_training_metrics

RADII = (2.0, 9.0, 18.0)  # the paper's proposal, AutoPlace's and the paper's (LCPR's) radius
GRIDS = ("cross", "full")
HINT = (
    "use --cell-sizes and --radii (the cross grid's centre is the config's data.cell_size and "
    "loss.neighbour_radius) and --dataroot instead"
)


@dataclass(frozen=True)
class CellPoint:
    """One (h, r) of the study; ``name`` is its run folder's prefix."""

    cell_size: float
    radius: int

    @property
    def name(self) -> str:
        return f"h{self.cell_size:g}-r{self.radius}"

    def overrides(self) -> list[str]:
        """The config overrides that make this point out of the study's base config."""
        return [f"data.cell_size={self.cell_size:g}", f"loss.neighbour_radius={self.radius}"]


def plan(
    cell_sizes: Sequence[float],
    radii: Sequence[int],
    grid: str = "cross",
    centre: tuple[float, int] = (1.0, 1),
) -> list[CellPoint]:
    """The study's points sorted by (h, r): ``full`` = every pair; ``cross`` = every h at the
    centre's r plus every r at the centre's h (the paper's h = 1 m, r = 1: 7 runs for 5 sizes and 3
    radii)."""
    if grid not in GRIDS:
        raise ConfigError(
            "--grid", f"expected one of {', '.join(GRIDS)}, got {grid!r}", "e.g. --grid cross"
        )
    if grid == "full":
        pairs = itertools.product(cell_sizes, radii)
    else:
        pairs = [*((h, centre[1]) for h in cell_sizes), *((centre[0], r) for r in radii)]
    return sorted(
        {CellPoint(float(h), int(r)) for h, r in pairs}, key=lambda p: (p.cell_size, p.radius)
    )


def scaled_levels(base: Config, cell_size: float) -> list[str]:
    """The ``loss.levels`` override for cell size h: every coarser level keeps its multiple of the
    base config's cell size, so the 4 m and 16 m levels over 1 m cells become 20 m and 80 m over
    5 m ones (a level must be a whole multiple of h); none when the base has no levels."""
    if not base.loss.levels:
        return []
    ratio = cell_size / base.data.cell_size
    levels = [{**lv.model_dump(), "cell_size": lv.cell_size * ratio} for lv in base.loss.levels]
    return [f"loss.levels={json.dumps(levels)}"]


def cell_configs(
    config: Path | str | None,
    dataroot: Path | str,
    points: Sequence[CellPoint],
    overrides: Sequence[str] = (),
) -> list[Config]:
    """Every point's config: the base config at (h, r), its coarser levels scaled with h."""
    base = load_config(config, [f"data.dataroot={Path(dataroot).resolve()}", *overrides])
    return point_configs(
        config,
        dataroot,
        points,
        overrides,
        hint=HINT,
        study="cell-size study",
        derived=lambda p: scaled_levels(base, p.cell_size),
    )


def parse_floats(text: str, option: str) -> list[float]:
    """``"0.5,1,2"`` → ``[0.5, 1.0, 2.0]`` (positive numbers); anything else is a ConfigError naming
    the option."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise ConfigError(
            option,
            f"expected a comma-separated list of positive numbers, got {text!r}",
            f"e.g. {option} 0.5,1,2,5,10",
        )
    return values


def check_radii(cfg: Config, source: str) -> None:
    """The table needs Recall at 2, 9 and 18 m: refuse a config whose eval.radii lack them."""
    missing = [r for r in RADII if r not in [float(x) for x in cfg.eval.radii]]
    if missing:
        raise ConfigError(
            source,
            f"eval.radii {cfg.eval.radii} lack {', '.join(f'{r:g}' for r in missing)} m, "
            "which the cell-size table reports",
            "keep the default eval.radii [2, 5, 9, 18, 25]",
        )


def census(cfg: Config, cell_sizes: Sequence[float], query_set: str = "val") -> dict[str, Any]:
    """Per cell size (key ``f"{h:g}"``): classes, training scans, queries and matched queries per
    map and in all."""
    from placecell.data import open_dataset
    from placecell.places.protocols import make_split

    d = cfg.data
    records = open_dataset(d.dataroot).records
    out: dict[str, Any] = {}
    for h in sorted({float(h) for h in cell_sizes}):
        split = make_split(records, d.protocol, h, d.split_unit, d.holdout_map)
        cells = split.classes.cells
        names = list(split.classes.map_names)
        maps = split.eval_maps()
        per = {
            m: {
                "classes": int(np.sum(cells[:, 2] == names.index(m))) if m in names else 0,
                "train_scans": len(split.maps[m].train),
                "queries": len(split.queries(m, query_set, matched=None)),
                "matched": len(split.queries(m, query_set, matched=True)),
            }
            for m in maps
        }
        total = {
            k: int(sum(v[k] for v in per.values())) for k in ("train_scans", "queries", "matched")
        }
        out[f"{h:g}"] = {"maps": per, "all": {"classes": split.classes.num_classes, **total}}
    return out


def score_run(csv_path: Path, query_set: str, radii: Sequence[float] = RADII) -> dict[str, Any]:
    """Both scorings of one run from its retrievals.csv (see the module docstring), per map and
    mean."""
    try:
        ret, meta = read_csv(csv_path.read_text(encoding="utf-8"), str(csv_path))
    except (OSError, ValueError) as exc:
        raise DataError(
            csv_path,
            f"cannot read the retrievals ({exc})",
            "delete the run's eval-last folder to redo it",
        ) from None
    missing = [r for r in radii if r not in ret.radii]
    if missing:
        raise DataError(
            csv_path,
            f"no {', '.join(f'{r:g}' for r in missing)} m radius (it has {list(ret.radii)})",
            "re-evaluate the run with the default eval.radii",
        )
    sub = ret.subset(np.array([s == query_set for s in ret.query_set], dtype=bool))
    if not len(sub):
        raise DataError(csv_path, f"no {query_set!r} queries", "pick --query-set val or test")
    n_cls = int(meta["num_classes"])
    cell = M.summarize(sub, n_cls, "cell", (1,))["sets"][query_set]
    out: dict[str, Any] = {"pose": {}, "cell": {}}
    for r in radii:
        rk = radius_key(r)
        eligible = sub.positives("pose")[:, list(sub.radii).index(r)] > 0
        pose = M.summarize(replace(sub, matched=eligible), n_cls, "pose", (1,))["sets"][query_set]
        out["pose"][rk] = _pick(pose, rk, (RECALL_1, recall_key("1%db")))
        out["cell"][rk] = _pick(cell, rk, (RECALL_1,))
    return out


def _pick(s: dict[str, Any], rk: str, keys: Sequence[str]) -> dict[str, Any]:
    """``{"n_queries": {map, "mean", "all"}, key: {map, "mean", "all"}}`` from one set of
    :func:`placecell.evaluation.metrics.summarize`; ``all`` counts every query once
    (:func:`~placecell.evaluation.schema.pooled`), ``mean`` every map once."""
    rows = {**s["maps"], "mean": s["mean"]}
    got = {"n_queries": {m: mm["n_queries"] for m, mm in rows.items()}}
    for key in keys:
        got[key] = {m: _finite(mm["radii"].get(rk, {}).get(key)) for m, mm in rows.items()}
        got[key][ALL] = pooled({m: {rk: got[key][m]} for m in s["maps"]}, got["n_queries"], rk)
    got["n_queries"][ALL] = sum(s["maps"][m]["n_queries"] for m in s["maps"])
    return got


def _finite(v: Any) -> float | None:
    return None if v is None or not np.isfinite(v) else float(v)


def run_cells(
    config: Path | str | None,
    dataroot: Path | str,
    points: Sequence[CellPoint],
    out: Path,
    overrides: Sequence[str] = (),
    *,
    query_set: str = "val",
    grid: str = "cross",
    command: str | None = None,
) -> dict[str, Any]:
    """Train and evaluate every point not done yet; returns (and writes) cells.json's content,
    cells.md, cells.png."""
    out = Path(out)
    if not points:
        raise ConfigError(
            out, "the study has no configurations", "give --cell-sizes and --radii values"
        )
    if query_set not in ("val", "test"):
        raise ConfigError(
            "--query-set", f"expected val or test, got {query_set!r}", "e.g. --query-set val"
        )
    cfgs = cell_configs(config, dataroot, points, overrides)
    check_radii(cfgs[0], f"{config or 'the defaults'} with overrides")
    header = {
        "command": command or provenance.command_line(),
        "machine": provenance.machine(),
        "config": str(config) if config is not None else None,
        "dataroot": str(dataroot),  # as given: the header's command runs from the same folder
        "overrides": list(overrides),
        "query_set": query_set,
        "grid": grid,
        "census": census(cfgs[0], [p.cell_size for p in points], query_set),
        "levels": [
            {"multiple": lv.cell_size / cfgs[0].data.cell_size, "weight": lv.weight}
            for lv in cfgs[0].loss.levels
        ],
    }
    run_grid(
        points,
        cfgs,
        out,
        lambda actions, errors: write_cells(collect(out, points, header, actions, errors), out),
    )
    return read_json(out / "cells.json")


def collect(
    out: Path,
    points: Sequence[CellPoint],
    header: dict[str, Any],
    actions: dict[str, str] | None = None,
    errors: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The study's result from the files in ``out``: per point its training numbers and both
    scorings."""
    entries = []
    for p in points:
        state, run = point_entry(
            out, p.name, (actions or {}).get(p.name), (errors or {}).get(p.name)
        )
        entry: dict[str, Any] = {
            "name": p.name,
            "cell_size": p.cell_size,
            "radius": p.radius,
            **state,
            "census": header["census"][f"{p.cell_size:g}"],
        }
        if run is not None:
            entry["train_s"] = train_seconds(run.metrics_json, entry.get("training") or {})
            ev_path = run.root / EVAL_FOLDER / "metrics.json"
            ev = read_evaluation(ev_path, REDO_HINT)
            entry.update(
                eval_file=str(ev_path),
                retrievals_file=str(run.root / EVAL_FOLDER / "retrievals.csv"),
                num_classes=ev["num_classes"],
                eval_s=float(sum(ev.get("timing", {}).values())),
                **score_run(run.root / EVAL_FOLDER / "retrievals.csv", header["query_set"]),
            )
        entries.append(entry)
    maps = sorted({m for c in header["census"].values() for m in c["maps"]}, key=map_order)
    return {
        "format": "placecell-cells",
        "version": 1,
        "placecell_version": __version__,
        "updated": datetime.now(UTC).isoformat(timespec="seconds"),
        **header,
        "radii": list(RADII),
        "maps": maps,
        "entries": entries,
    }


def train_seconds(metrics_json: Path, training: dict[str, Any]) -> float | None:
    """The training loop's wall time: metrics.json's ``train_seconds`` (partial epochs and resumes
    included), else the sum of its epochs' times."""
    got = read_training_metrics(metrics_json, REDO_HINT).get("train_seconds")
    return float(got) if got is not None else training.get("train_s")
