"""Why an untrained PointNet++ retrieves well, and what its BatchNorm statistics do to it.

    .venv/bin/python bench/bench_untrained.py --checkpoint RUN/checkpoints/last.pt \\
        [--stats OTHER/checkpoints/last.pt] [--out runs/bench-untrained]

``--checkpoint`` is a model as initialised (``placecell train ... train.max_steps=0``) or any
trained one, without the embedding neck (``model.neck=none``: the script reads raw
embeddings). The script reports, over the checkpoint's own training scans (evaluation views):

* the **spread of the raw embeddings**: their mean length, the length of their mean, the mean
  cosine of each to their mean and the range of the per-channel standard deviations. An
  untrained network's embeddings are nearly one vector (our reading: PyTorch's default
  initialisation shrinks what varies between scans at every random layer, while the biases
  stay);
* Recall@1 (all validation and test queries, 2 / 9 / 18 m) of the model **as it is** and with
  every embedding channel **standardised** over the training scans (the embedding layer's
  weight and bias rescaled: the same map as ``model.neck=batchnorm`` in eval mode);
* with ``--stats`` (a checkpoint of the same model whose BatchNorms tracked training batches,
  e.g. one epoch at ``train.lr=1e-12``): Recall@1 with the running statistics taken from it for
  one set-abstraction level at a time, the FC layers, and all of them; the rest keep the
  checkpoint's own.

Every variant is a checkpoint written to ``--out`` and scored by ``placecell evaluate``'s
:func:`~placecell.evaluation.evaluate.evaluate_checkpoint`, so its folder holds the usual
``metrics.json`` and ``retrievals.csv``. Prints a table and writes ``untrained.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import torch

from placecell.console import print_table
from placecell.evaluation.embed import embed_records
from placecell.evaluation.evaluate import evaluate_checkpoint, load_for_eval
from placecell.evaluation.schema import groups, pooled_recall

RADII = ("2", "9", "18")


def raw_embeddings(checkpoint: Path) -> torch.Tensor:
    """The unnormalised embeddings (float64) of the checkpoint's training scans, evaluation
    views."""
    trained, dataset, split = load_for_eval(checkpoint)
    model = trained.model
    if model.neck is not None:
        raise SystemExit(
            f"{checkpoint}: this model standardises its embedding (model.neck=batchnorm), so its "
            "raw embeddings are not what it retrieves with; train the checkpoint to study with "
            "model.neck=none"
        )
    model.normalize = False
    emb, _ = embed_records(
        model,
        dataset,
        split.train_records(),
        decimation=trained.config.augment.decimation,
        seed=trained.config.train.seed,
        batch_size=64,
    )
    return torch.as_tensor(emb, dtype=torch.float64)


def spread(checkpoint: Path) -> tuple[dict[str, float], torch.Tensor, torch.Tensor]:
    """Statistics of the raw (unnormalised) embeddings of the training scans, and their
    per-channel mean and standard deviation."""
    e = raw_embeddings(checkpoint)
    mu, sd = e.mean(0), e.std(0)
    stats = {
        "scans": len(e),
        "mean_length": float(e.norm(dim=1).mean()),
        "length_of_mean": float(mu.norm()),
        "mean_cosine_to_mean": float(torch.nn.functional.cosine_similarity(e, mu[None]).mean()),
        "channel_std_min": float(sd.min()),
        "channel_std_median": float(sd.median()),
        "channel_std_max": float(sd.max()),
    }
    return stats, mu, sd


def standardised(ckpt: dict, mu: torch.Tensor, sd: torch.Tensor) -> dict:
    """``ckpt`` with each embedding channel standardised: ``W ← W / σ``, ``b ← (b − μ) / σ``."""
    out = dict(ckpt)
    state = dict(ckpt["model"])
    w, b = state["encoder.embedding.weight"], state["encoder.embedding.bias"]
    state["encoder.embedding.weight"] = (w.double() / sd[:, None]).to(w.dtype)
    state["encoder.embedding.bias"] = ((b.double() - mu) / sd).to(b.dtype)
    out["model"] = state
    return out


def group_of(key: str) -> str | None:
    """``L0``, ``L1``, … for a set-abstraction level's BatchNorm buffer, ``fc`` for the FC
    layers', None for anything else."""
    if ".levels." in key:
        return "L" + key.split(".levels.")[1].split(".")[0]
    return "fc" if ".fc." in key else None


def with_statistics(ckpt: dict, donor: dict, group: str) -> dict:
    """``ckpt`` with the BatchNorm running statistics of ``group`` (``L0``, ``L1``, … for the
    set-abstraction levels, ``fc``, or ``all`` of them) taken from ``donor``."""
    out, state = dict(ckpt), dict(ckpt["model"])
    for key in state:
        if not key.endswith(("running_mean", "running_var", "num_batches_tracked")):
            continue
        part = group_of(key)
        if part is not None and group in ("all", part):
            state[key] = donor["model"][key]
    out["model"] = state
    return out


def score(ckpt: dict, name: str, out: Path) -> dict[str, dict[str, float | None]]:
    """Recall@1 over all queries of each query set, at :data:`RADII`."""
    path = out / f"{name}.pt"
    torch.save(ckpt, path)
    metrics = evaluate_checkpoint(path, out_dir=out / name)["metrics"]["sets"]
    result = {}
    for qset, s in metrics.items():
        pooled = pooled_recall(groups(s))
        result[qset] = {r: pooled.get(r) for r in RADII}
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--stats", type=Path, help="a checkpoint whose BatchNorm statistics to lend")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-untrained"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    stats, mu, sd = spread(args.checkpoint)
    ckpt = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    variants = {"as it is": ckpt, "standardised": standardised(ckpt, mu, sd)}
    if args.stats is not None:
        donor = torch.load(args.stats, map_location="cpu", weights_only=False)
        parts = {group_of(k) for k in donor["model"]} - {None, "fc"}
        levels = sorted(parts, key=lambda p: int(p[1:]))
        for group in [*levels, "fc", "all"]:
            variants[f"statistics of {group}"] = with_statistics(ckpt, donor, group)
    recall = {name: score(c, name.replace(" ", "-"), args.out) for name, c in variants.items()}
    report = {
        "checkpoint": str(args.checkpoint),
        "stats": str(args.stats) if args.stats else None,
        "machine": platform.processor() or platform.machine(),
        "spread": stats,
        "recall_at_1_all_queries": recall,
    }
    (args.out / "untrained.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(stats, indent=2))
    rows = [
        [name] + [r.get(q, {}).get(k) for q in ("val", "test") for k in RADII]
        for name, r in recall.items()
    ]
    head = [f"{q} R@1 {r} m" for q in ("val", "test") for r in RADII]
    print_table("Recall@1 over all queries", ["variant", *head], rows)


if __name__ == "__main__":
    main()
