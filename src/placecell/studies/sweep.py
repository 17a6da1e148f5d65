"""The paper's appendix sweep in one call: embedding size × point decimation × normalisation
(× seeds).

Every grid point is one run of :func:`placecell.training.loop.train` in the sweep folder
(``<out>/emb512-dec20-normon-seed0-<timestamp>/``), evaluated once on its ``last.pt``
(:mod:`placecell.studies.runner` makes both resumable). The table — the paper's layout: a row
group per configuration with rows Recall@1 and Recall@1 %, a column per map, then epoch time,
training time and parameters — is computed from the runs' own ``metrics.json`` files every
time, and written atomically as ``sweep.md`` and ``sweep.json`` after each configuration, so a
killed sweep leaves a valid table of what it finished and picks up where it stopped.

Example::

    points = plan([16, 256], [20, 10], [True, False], seeds=[0])
    result = run_sweep(
        "lite", "worlds/small", points, Path("runs/sweep"), ["train.epochs=1"]
    )
    columns, rows = table(result)

The grid machinery is shared by every study made of independent runs (``bench sweep``, ``bench
cells``): :func:`point_configs` resolves and checks every point's config up front,
:func:`run_grid` trains and evaluates the points in order (one failed point is recorded, not
fatal) and rewrites the study's table after each, :func:`point_entry` reads one point's state
back from its run folder. A point is anything with a ``name`` and an ``overrides()`` list
(:class:`GridPoint`).
"""

from __future__ import annotations

import itertools
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

from placecell import __version__
from placecell.config import Config, load_config
from placecell.console import info, warn
from placecell.errors import ConfigError, DataError, PlacecellError
from placecell.evaluation.schema import (
    PERCENT_KEYS,
    RECALL_1,
    Evaluation,
    radius_key,
    read_evaluation,
    recall_key,
)
from placecell.runs import RunDir
from placecell.studies import provenance
from placecell.studies.runner import (
    EVAL_FOLDER,
    REDO_HINT,
    ensure_run,
    evaluated,
    read_json,
    run_folders,
    training_numbers,
)
from placecell.studies.sweep_report import write_sweep
from placecell.tables import map_order

SWITCH = {
    "on": True,
    "off": False,
    "true": True,
    "false": False,
    "1": True,
    "0": False,
    "yes": True,
    "no": False,
}


@dataclass(frozen=True)
class SweepPoint:
    """One configuration of the grid; ``name`` is its run folder's prefix."""

    embedding: int
    decimation: int
    normalize: bool
    seed: int

    @property
    def name(self) -> str:
        return (
            f"emb{self.embedding}-dec{self.decimation}-norm{'on' if self.normalize else 'off'}"
            f"-seed{self.seed}"
        )

    def overrides(self) -> list[str]:
        """The config overrides that make this point out of the sweep's base config."""
        return [
            f"model.embedding_dim={self.embedding}",
            f"augment.decimation={self.decimation}",
            f"model.normalize={str(self.normalize).lower()}",
            f"train.seed={self.seed}",
        ]


def plan(
    embeddings: Sequence[int],
    decimations: Sequence[int],
    normalize: Sequence[bool],
    seeds: Sequence[int],
) -> list[SweepPoint]:
    """The full grid, embedding size outermost (the paper's row order), duplicates dropped."""
    points = [
        SweepPoint(e, d, n, s)
        for e, d, n, s in itertools.product(embeddings, decimations, normalize, seeds)
    ]
    return list(dict.fromkeys(points))


def parse_ints(text: str, option: str, minimum: int = 1, example: str = "16,512,1024") -> list[int]:
    """``"16,512,1024"`` → ``[16, 512, 1024]``; anything else is a ConfigError naming the option."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or min(values) < minimum:
        kind = "positive integers" if minimum == 1 else f"integers ≥ {minimum}"
        raise ConfigError(
            option,
            f"expected a comma-separated list of {kind}, got {text!r}",
            f"e.g. {option} {example}",
        )
    return values


def parse_switches(text: str, option: str) -> list[bool]:
    """``"on,off"`` → ``[True, False]``."""
    words = [v.strip().lower() for v in text.split(",") if v.strip()]
    if not words or any(w not in SWITCH for w in words):
        raise ConfigError(
            option,
            f"expected a comma-separated list of on/off, got {text!r}",
            f"e.g. {option} on,off",
        )
    return [SWITCH[w] for w in words]


class GridPoint(Protocol):
    """One configuration of a study grid: its run folder's prefix and the overrides that make it."""

    @property
    def name(self) -> str: ...

    def overrides(self) -> list[str]: ...


SWEEP_HINT = (
    "use --embedding, --decimation, --normalize, --seeds (train.seed in the config is the first "
    "seed) and --dataroot instead"
)


def point_configs(
    config: Path | str | None,
    dataroot: Path | str,
    points: Sequence[GridPoint],
    overrides: Sequence[str] = (),
    hint: str = SWEEP_HINT,
    study: str = "sweep",
    derived: Callable[[GridPoint], list[str]] | None = None,
) -> list[Config]:
    """Every point's resolved config, all checked before any training starts.

    An override of a key the grid sets itself (or of ``data.dataroot``) is refused with ``hint``.
    ``derived(point)`` gives overrides applied last, for keys that follow from the point and the
    base config together (the cell study's coarser levels).
    """
    swept = {o.partition("=")[0] for o in points[0].overrides()} if points else set()
    for item in overrides:
        if item.partition("=")[0].strip() in swept | {"data.dataroot"}:
            raise ConfigError(f"override {item!r}", f"the {study} sets this key itself", hint)
    root = Path(
        dataroot
    ).resolve()  # the runs' stored configs then compare equal from any working folder
    return [
        load_config(
            config,
            [f"data.dataroot={root}", *p.overrides(), *overrides, *(derived(p) if derived else [])],
        )
        for p in points
    ]


def run_grid(
    points: Sequence[GridPoint],
    cfgs: Sequence[Config],
    out: Path,
    write: Callable[[dict[str, str], dict[str, str]], None],
) -> None:
    """Train and evaluate every point not done yet (:func:`ensure_run`), calling
    ``write(actions, errors)`` after each.

    A point whose training raises an error other than a data / config problem is recorded in
    ``errors`` (name → message) and the grid goes on with the next one, so one broken point
    never loses the others; ``actions`` maps a name to what :func:`ensure_run` did.
    """
    out.mkdir(parents=True, exist_ok=True)
    actions: dict[str, str] = {}
    errors: dict[str, str] = {}
    for i, (point, cfg) in enumerate(zip(points, cfgs), 1):
        info(f"[{i}/{len(points)}] {point.name}")
        try:
            actions[point.name] = ensure_run(cfg, out, point.name).action
        except PlacecellError:
            raise
        except Exception as exc:  # noqa: BLE001 - one broken point must not lose the rest of the study
            errors[point.name] = f"{type(exc).__name__}: {exc}"
            warn(f"{point.name} failed: {errors[point.name]}\n{traceback.format_exc(limit=3)}")
        write(actions, errors)


def point_entry(
    out: Path, name: str, action: str | None, error: str | None
) -> tuple[dict[str, Any], RunDir | None]:
    """A point's state from its run folder: status (pending / failed / done), run, training numbers.

    Returns the entry and, when the point is done (trained and evaluated), its run folder.
    """
    entry: dict[str, Any] = {"status": "pending", "action": action}
    done = None
    folders = run_folders(out, name)
    if folders:
        run = RunDir(folders[0])
        entry["run"] = run.name
        if run.metrics_json.is_file():
            entry["training"] = training_numbers(run.root)
        if error is None and run.last.is_file() and evaluated(run):
            entry["status"], done = "done", run
    if error is not None:
        entry.update(status="failed", error=error)
    return entry, done


def run_sweep(
    config: Path | str | None,
    dataroot: Path | str,
    points: Sequence[SweepPoint],
    out: Path,
    overrides: Sequence[str] = (),
    *,
    query_set: str = "val",
    radius: float = 18.0,
    command: str | None = None,
) -> dict[str, Any]:
    """Train and evaluate every point not done yet; returns (and writes) the sweep's table as
    sweep.json's content.

    A point whose training raises an error other than a data / config problem is recorded as
    failed (the message in sweep.json and the table) and the sweep goes on with the next one.
    """
    out = Path(out)
    if not points:
        raise ConfigError(
            out,
            "the sweep has no configurations",
            "give --embedding, --decimation and --normalize values",
        )
    cfgs = point_configs(config, dataroot, points, overrides)
    header = {
        "command": command or provenance.command_line(),
        "machine": provenance.machine(),
        "config": str(config) if config is not None else None,
        "dataroot": str(dataroot),  # as given: the header's command runs from the same folder
        "overrides": list(overrides),
        "query_set": query_set,
        "radius": float(radius),
    }
    run_grid(
        points,
        cfgs,
        out,
        lambda actions, errors: write_sweep(collect(out, points, header, actions, errors), out),
    )
    return read_json(out / "sweep.json")


def collect(
    out: Path,
    points: Iterable[SweepPoint],
    header: dict[str, Any],
    actions: dict[str, str] | None = None,
    errors: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The sweep's result from the files in ``out``: per point its run's training and evaluation
    numbers."""
    qset, radius = header.get("query_set", "val"), float(header.get("radius", 18.0))
    entries = [
        _entry(out, p, qset, radius, (actions or {}).get(p.name), (errors or {}).get(p.name))
        for p in points
    ]
    maps = sorted({m for e in entries for m in e.get(RECALL_1, {}) if m != "mean"}, key=map_order)
    done = [e for e in entries if e["status"] == "done"]
    return {
        "format": "placecell-sweep",
        "version": 1,
        "placecell_version": __version__,
        "updated": datetime.now(UTC).isoformat(timespec="seconds"),
        **header,
        "percent_of": done[0]["percent_of"] if done else None,
        "k_one_percent": done[0]["k_one_percent"] if done else None,
        "maps": maps,
        "seeds": sorted({e["seed"] for e in entries}),
        "entries": entries,
    }


def _entry(
    out: Path,
    point: SweepPoint,
    query_set: str,
    radius: float,
    action: str | None,
    error: str | None,
) -> dict[str, Any]:
    """One point's row group from its run folder (status pending / failed / done)."""
    state, run = point_entry(out, point.name, action, error)
    entry: dict[str, Any] = {"name": point.name, **asdict(point), **state}
    if run is not None:
        ev = run.root / EVAL_FOLDER / "metrics.json"
        entry.update(_recalls(read_evaluation(ev, REDO_HINT), ev, query_set, radius))
    return entry


def _recalls(ev: Evaluation, path: Path, qset: str, radius: float) -> dict[str, Any]:
    """Recall@1 and Recall@1 % per map and their mean (MAR) at ``radius`` for one query set."""
    rk = radius_key(radius)
    sets = ev["metrics"]["sets"]
    if rk not in [radius_key(r) for r in ev["metrics"]["radii"]]:
        raise DataError(
            path,
            f"the evaluation has no {radius:g} m radius (it has {ev['metrics']['radii']})",
            "pick a radius of the run's eval.radii",
        )
    if qset not in sets:
        raise DataError(
            path,
            f"the evaluation has no {qset!r} queries (it has {', '.join(sets) or 'none'})",
            "pick --query-set val or test (the paper's tables use val)",
        )
    s = sets[qset]
    pk = PERCENT_KEYS[ev.get("percent_of", "classes")]
    rows = {**s["maps"], "mean": s["mean"]}
    get = lambda mm, key: mm.get("radii", {}).get(rk, {}).get(key)  # noqa: E731
    return {
        "eval_file": str(path),
        "percent_of": ev.get("percent_of", "classes"),
        "k_one_percent": {name: mm["k"][pk] for name, mm in s["maps"].items()},
        "n_queries": {name: mm.get("n_queries") for name, mm in rows.items()},
        RECALL_1: {name: get(mm, RECALL_1) for name, mm in rows.items()},
        "recall@1%": {name: get(mm, recall_key(pk)) for name, mm in rows.items()},
    }
