"""Training end to end with each encoder × objective,
bf16, and exact resume of a contrastive run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from helpers import assert_same_weights, history, make_loop_world, tiny_config, weights
from placecell.errors import CheckpointError, ConfigError
from placecell.evaluation.evaluate import evaluate_checkpoint
from placecell.models.trained import load_checkpoint, load_trained
from placecell.training.loop import train

RANGE_IMAGE = [
    "model.encoder=range_image",
    "model.range_image={cols: 64, channels: [4, 8, 8, 8, 8], feature_dim: 16, heads: 2}",
]
CONTRASTIVE = ["train.objective=contrastive"]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_loop_world(tmp_path_factory.mktemp("loop") / "world")


@pytest.mark.parametrize("encoder", ["pointnet2", "range_image"])
@pytest.mark.parametrize("objective", ["classification", "contrastive"])
def test_each_encoder_trains_with_each_objective(
    world: Path, tmp_path: Path, encoder: str, objective: str
) -> None:
    extra = [
        *(RANGE_IMAGE if encoder == "range_image" else []),
        f"train.objective={objective}",
        "train.max_steps=3",
        "train.epochs=1",
    ]
    run = train(tiny_config(world, tmp_path, *extra))
    m = json.loads((run / "metrics.json").read_text())
    assert m["objective"] == objective and m["encoder"] == encoder and m["steps"] == 3
    assert f"({encoder}, {objective}, fp32)" in (run / "train.log").read_text()
    assert all(torch.isfinite(v).all() for v in weights(run / "checkpoints" / "last.pt").values())
    trained = load_trained(run)
    assert (trained.model.head is None) == (objective == "contrastive")
    assert ("head.weight" in weights(run / "checkpoints" / "last.pt")) == (
        objective == "classification"
    )
    x = torch.randn(2, 1, 32, 64) * 20 if encoder == "range_image" else torch.randn(2, 48, 5)
    emb = trained.model.embed(x)
    assert emb.shape == (2, 16) and torch.allclose(emb.norm(dim=1), torch.ones(2), atol=1e-5)


@pytest.fixture(scope="module")
def straight(world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-epoch contrastive range-image run with
    validation: the reference for the resume test."""
    return train(
        tiny_config(
            world, tmp_path_factory.mktemp("runs"), *CONTRASTIVE, *RANGE_IMAGE, "run.name=tri"
        )
    )


def test_contrastive_run_validates_and_evaluates_through_the_same_path(straight: Path) -> None:
    m = json.loads((straight / "metrics.json").read_text())
    assert (
        m["status"] == "finished" and m["steps"] == 16
    )  # 64 scans, all with positives → 8 batches of 4 × 2
    for h in m["history"]:
        assert math.isfinite(h["loss"]) and 0 <= h["accuracy"] <= 1
        assert h["val"]["n_queries"] > 0 and 0 <= h["val"]["recall@1/18m"] <= 1
    result = evaluate_checkpoint(straight / "checkpoints" / "best.pt")
    out = Path(result["out_dir"])
    assert (out / "metrics.json").is_file() and (out / "retrievals.csv").is_file()
    assert result["index"]["metric"] == "ip"  # normalised embeddings


@pytest.mark.parametrize("stop_at", [3, 11], ids=["epoch-1", "epoch-2"])
def test_contrastive_resume_matches_an_uninterrupted_run(
    world: Path, straight: Path, tmp_path: Path, stop_at: int
) -> None:
    extra = [*CONTRASTIVE, *RANGE_IMAGE]
    run = train(
        tiny_config(world, tmp_path, *extra, f"train.max_steps={stop_at}", "train.workers=1")
    )
    assert load_checkpoint(run)[1]["step"] == stop_at
    train(tiny_config(world, tmp_path, *extra), resume=run)
    assert_same_weights(straight / "checkpoints" / "last.pt", run / "checkpoints" / "last.pt")
    assert [h["loss"] for h in history(run)] == [h["loss"] for h in history(straight)]


def test_resume_refuses_another_objective(world: Path, straight: Path) -> None:
    with pytest.raises(CheckpointError, match="train.objective=contrastive"):
        train(tiny_config(world, straight.parent, *RANGE_IMAGE), resume=straight)


def test_contrastive_refuses_batches_the_places_cannot_fill(world: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="train.batch_size.*no full contrastive batch"):
        train(tiny_config(world, tmp_path, *CONTRASTIVE, "train.batch_size=72"))
    # 0.5 m: a scan has at most 2 others at its pose, K = 4 needs 3
    with pytest.raises(ConfigError, match="no full contrastive batch"):
        train(
            tiny_config(
                world,
                tmp_path,
                *CONTRASTIVE,
                "contrastive.positive_radius=0.5",
                "contrastive.scans_per_place=4",
            )
        )


def test_bf16_autocast_trains_reproducibly_and_differs_from_fp32(
    world: Path, tmp_path: Path
) -> None:
    steps = ["train.max_steps=4", "train.epochs=1", "train.val_every=0"]
    a = train(tiny_config(world, tmp_path, "train.precision=bf16", *steps))
    b = train(tiny_config(world, tmp_path, "train.precision=bf16", *steps))
    fp32 = train(tiny_config(world, tmp_path, *steps))
    assert_same_weights(a / "checkpoints" / "last.pt", b / "checkpoints" / "last.pt")
    wa, wf = weights(a / "checkpoints" / "last.pt"), weights(fp32 / "checkpoints" / "last.pt")
    assert all(torch.isfinite(v).all() for v in wa.values() if v.is_floating_point())
    assert wa["head.weight"].dtype == torch.float32  # autocast leaves the weights in float32
    assert not torch.equal(wa["head.weight"], wf["head.weight"])
    assert json.loads((a / "metrics.json").read_text())["precision"] == "bf16"
