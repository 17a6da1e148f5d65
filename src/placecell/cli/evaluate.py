"""``placecell evaluate``: Recall@K tables, retrievals.csv, metrics and plots for a trained run, an
ensemble of checkpoints (``--ensemble mean|concat``) or Scan Context."""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import typer

from placecell.cli.app import app
from placecell.cli.options import Protocol, SplitUnit


class IndexKind(str, Enum):
    exact = "exact"
    hnsw = "hnsw"
    ivfpq = "ivfpq"


class Method(str, Enum):
    model = "model"
    scan_context = "scan-context"


class Aggregation(str, Enum):
    mean = "mean"
    concat = "concat"


def print_result(result: dict) -> None:
    """The console view of an evaluation (a model's or a baseline's):
    one Recall@1 table per query set."""
    from placecell.console import info, print_table
    from placecell.evaluation.markdown import table_rows

    for qset in result["metrics"]["sets"]:
        columns, rows = table_rows(result, qset)
        print_table(
            f"{qset} queries: Recall@1 ({result['metrics']['distance']} distance)",
            columns,
            rows,
            caption=f"{result['num_classes']:,} classes; 1 % = {result['percent_of']}",
        )
    if result["problems"]["count"]:
        info(
            f"{result['problems']['count']} scans could not be loaded: "
            f"{result['problems']['by_kind']} (listed in metrics.json)"
        )
    info(
        f"wrote {result['files']['metrics_md']}, metrics.json, "
        f"retrievals.csv and plots/ in {result['out_dir']}"
    )


def _scan_context(
    dataroot: Path, protocol: str, split_unit: str, cell_size: float, out: Path | None, workers: int
) -> dict:
    """Scan Context on ``dataroot`` split by ``protocol``, with the default eval settings
    (no checkpoint)."""
    from datetime import datetime

    from placecell.config import Config, home
    from placecell.data import open_dataset
    from placecell.evaluation.scan_context import evaluate_scan_context
    from placecell.places.protocols import make_split

    dataset = open_dataset(dataroot)
    try:
        split = make_split(dataset.records, protocol, cell_size, split_unit)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    out_dir = (
        out if out is not None else home() / "runs" / f"scan-context-{datetime.now():%Y%m%d-%H%M%S}"
    )
    cfg_eval = Config.model_validate({"data": {"protocol": protocol}}).eval  # its defaults
    return evaluate_scan_context(dataset, split, cfg_eval, out_dir, workers=workers)


def _ensemble(
    checkpoints: list[Path],
    run: Path | None,
    aggregation: str,
    dataroot: Path | None,
    protocol: str,
    holdout_map: str | None,
    out: Path | None,
    device: str,
    workers: int,
    kind: str,
) -> dict:
    """The ensemble of ``checkpoints`` on the split the options name (see
    :func:`placecell.evaluation.ensemble.evaluate_ensemble`)."""
    from placecell.evaluation.ensemble import evaluate_ensemble

    if run is not None or not checkpoints:
        raise typer.BadParameter(
            "--ensemble takes its models as --checkpoint CKPT, once per model (no --run)"
        )
    if holdout_map is not None and protocol != "paper":
        raise typer.BadParameter(
            f"--holdout-map sets the holdout split; it does not combine with --protocol {protocol}"
        )
    return evaluate_ensemble(
        checkpoints,
        aggregation,
        dataroot=dataroot,
        protocol=protocol,
        holdout_map=holdout_map,
        out_dir=out,
        device=device,
        workers=workers,
        index_kind=kind,
    )


@app.command(
    short_help="Recall@K and F1max of a run, an ensemble or Scan Context, per map and mean.",
    epilog="Examples:  placecell evaluate --run runs/latest  |  "
    "placecell evaluate --checkpoint runs/latest/checkpoints/best.pt --out results/best  |  "
    "placecell evaluate --run runs/latest --dataroot worlds/small/nuscenes --json  |  "
    "placecell evaluate --method scan-context --dataroot worlds/small/nuscenes --protocol "
    "lcpr --out results/sc  |  "
    "placecell evaluate --checkpoint a/checkpoints/last.pt --checkpoint b/checkpoints/last.pt "
    "--ensemble mean --holdout-map boston-seaport --out results/ens",
)
def evaluate(
    method: Method = typer.Option(
        Method.model,
        "--method",
        help="model: a trained run; scan-context: the Scan Context baseline (no checkpoint).",
    ),
    run: Path | None = typer.Option(
        None, "--run", help="Run folder (its checkpoints/best.pt, else last.pt)."
    ),
    checkpoint: list[Path] | None = typer.Option(
        None, "--checkpoint", help="A checkpoint file (.pt); repeat it with --ensemble."
    ),
    ensemble: Aggregation | None = typer.Option(
        None,
        "--ensemble",
        help="model: evaluate the --checkpoint models together, their "
        "L2-normalised embeddings averaged (mean) or concatenated.",
    ),
    holdout_map: str | None = typer.Option(
        None,
        "--holdout-map",
        help="--ensemble: score on this map's holdout split (database its "
        "earlier 90 %, queries the later 10 %) instead of --protocol.",
    ),
    dataroot: Path | None = typer.Option(
        None,
        "--dataroot",
        help="Dataset root; model default: the run's data.dataroot; required for scan-context.",
    ),
    protocol: Protocol = typer.Option(
        Protocol.paper, "--protocol", help="scan-context, --ensemble: split protocol."
    ),
    split_unit: SplitUnit = typer.Option(
        SplitUnit.keyframe,
        "--split-unit",
        help="scan-context: split by keyframe (paper) or whole scenes.",
    ),
    cell_size: float = typer.Option(
        1.0, "--cell-size", help="scan-context: class cell size, metres."
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Output folder; default: <run>/eval-<checkpoint>/, "
        "for scan-context runs/scan-context-<YYYYmmdd-HHMMSS>/.",
    ),
    kind: IndexKind = typer.Option(
        IndexKind.exact, "--kind", help="model: FAISS index, exact, hnsw or ivfpq."
    ),
    device: str = typer.Option("cpu", help="model: torch device for embedding (cpu, cuda)."),
    workers: int = typer.Option(
        0, min=0, help="DataLoader workers that load (and decimate) scans."
    ),
    allow_other_data: bool = typer.Option(
        False,
        "--allow-other-data",
        help="model: evaluate on data whose class set differs (out of domain).",
    ),
    json_out: bool = typer.Option(
        False, "--json", help="Print metrics.json on stdout instead of tables."
    ),
) -> None:
    """Recall@1/5/10/1 % at 2-25 m per map and mean, chance level and F1max of a trained run, an
    ensemble or Scan Context.

    Encodes the database and the val / test queries, searches each query in its own map's index
    and writes metrics.json, metrics.md, retrievals.csv and plots/.
    """
    import json

    from placecell.evaluation.evaluate import evaluate_checkpoint

    if protocol is Protocol.holdout:
        raise typer.BadParameter(
            "the holdout split is set by --holdout-map MAP (with --ensemble), "
            "not by --protocol holdout"
        )
    if holdout_map is not None and ensemble is None:
        raise typer.BadParameter(
            "--holdout-map applies to --ensemble; a single run is scored on its own split"
        )
    if method is Method.scan_context:
        if run is not None or checkpoint or ensemble is not None:
            raise typer.BadParameter(
                "--method scan-context takes no --run or --checkpoint (it has no trained "
                "model) and no --ensemble; drop them, or use --method model"
            )
        if dataroot is None:
            raise typer.BadParameter(
                "--method scan-context needs --dataroot DIR (the dataset to evaluate on)"
            )
        if not cell_size > 0:
            raise typer.BadParameter(f"--cell-size must be positive metres, got {cell_size}")
        result = _scan_context(dataroot, protocol.value, split_unit.value, cell_size, out, workers)
    elif ensemble is not None:
        result = _ensemble(
            checkpoint or [],
            run,
            ensemble.value,
            dataroot,
            protocol.value,
            holdout_map,
            out,
            device,
            workers,
            kind.value,
        )
    else:
        if (run is None) == (not checkpoint):
            raise typer.BadParameter(
                "--method model needs exactly one of --run RUN or --checkpoint CKPT "
                "(or use --method scan-context --dataroot DIR for the baseline)"
            )
        if checkpoint and len(checkpoint) > 1:
            raise typer.BadParameter(
                f"{len(checkpoint)} --checkpoint options need --ensemble mean or concat "
                "(one model is evaluated at a time otherwise)"
            )
        if not checkpoint:
            best = run / "checkpoints" / "best.pt"
            checkpoint = [best if best.is_file() else run]
        result = evaluate_checkpoint(
            checkpoint[0],
            dataroot=dataroot,
            out_dir=out,
            device=device,
            workers=workers,
            index_kind=kind.value,
            allow_other_data=allow_other_data,
        )
    if json_out:
        typer.echo(json.dumps(result))
        return
    print_result(result)
