"""``train.head=sampled``: the Partial FC head in real training runs — shards beside last.pt, exact
resume, re-sharding from 2 torchrun ranks to 1, synthetic distractor classes, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from helpers import (
    STEPS_PER_EPOCH,
    assert_same_weights,
    history,
    make_loop_world,
    tiny_config,
    torchrun,
)
from placecell.config import dump, load_config
from placecell.errors import CheckpointError, ConfigError
from placecell.models.partial_fc.shards import FORMAT
from placecell.models.trained import load_checkpoint, load_trained
from placecell.training.loop import train

SAMPLED = [
    "train.head=sampled",
    "train.sample_rate=0.5",
    "train.hard_negatives=true",
    "train.val_every=0",
]


def shards(run: Path) -> list[Path]:
    return sorted((run / "checkpoints").glob("last.head-*.pt"))


def head_rows(run: Path) -> dict[str, torch.Tensor]:
    """The full head (every rank's rows joined) that last.pt names."""
    meta = load_checkpoint(run)[1]["head"]
    parts = [torch.load(run / "checkpoints" / f, weights_only=True) for f in meta["files"]]
    return {k: torch.cat([p["rows"][k] for p in parts]) for k in parts[0]["rows"]}


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_loop_world(tmp_path_factory.mktemp("loop") / "world")


@pytest.fixture(scope="module")
def straight(world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train(tiny_config(world, tmp_path_factory.mktemp("runs"), *SAMPLED, "run.name=straight"))


def test_sampled_head_trains_and_writes_its_shard_beside_last(straight: Path) -> None:
    m = json.loads((straight / "metrics.json").read_text())
    assert m["status"] == "finished" and m["steps"] == 2 * STEPS_PER_EPOCH
    assert m["head"]["kind"] == "sampled" and m["head"]["classes"] == m["num_classes"]
    assert (
        m["head"]["optimizer"] == "RowAdam"
        and m["head"]["state_bytes_per_class"] == (16 + 1) * 4 * 3 + 4
    )
    assert all(h["loss"] > 0 and 0 <= h["accuracy"] <= 1 for h in m["history"])
    assert [p.name for p in shards(straight)] == [
        f"last.head-{2 * STEPS_PER_EPOCH:07d}.rank0-of-1.pt"
    ]
    shard = torch.load(shards(straight)[0], weights_only=True)
    assert (
        shard["format"] == FORMAT
        and shard["class_start"] == 0
        and shard["class_stop"] == m["num_classes"]
    )
    assert shard["steps"] == 2 * STEPS_PER_EPOCH and set(shard["rows"]) == {
        "weight",
        "exp_avg",
        "exp_avg_sq",
        "step",
    }
    ckpt = load_checkpoint(straight)[1]
    assert not any(k.startswith("head.") for k in ckpt["model"])  # the rows are not in the model
    steps = shard["rows"][
        "step"
    ]  # per-row Adam step counts: a row counts only the steps that sampled it
    assert int(steps.min()) < 2 * STEPS_PER_EPOCH and int(steps.max()) <= 2 * STEPS_PER_EPOCH


def test_the_rows_take_the_decoders_own_sgd_where_the_config_gives_one(
    world: Path, tmp_path: Path
) -> None:
    run = train(
        tiny_config(
            world,
            tmp_path,
            *SAMPLED,
            "train.head_optimizer=sgd",
            "train.head_lr=0.05",
            "train.max_steps=3",
        )
    )
    m = json.loads((run / "metrics.json").read_text())
    assert m["head"]["optimizer"] == "RowSGD"
    assert m["head"]["state_bytes_per_class"] == (16 + 1) * 4 * 2 + 4  # rows, momentum, step
    shard = torch.load(shards(run)[0], weights_only=True)
    assert set(shard["rows"]) == {"weight", "momentum_buffer", "step"}
    assert load_checkpoint(run)[1]["head"]["optimizer"]["param_groups"][0]["lr"] < 0.05


def test_last_pt_loads_for_evaluation_without_the_head_files(
    straight: Path, tmp_path: Path
) -> None:
    bare = tmp_path / "last.pt"
    bare.write_bytes(
        (straight / "checkpoints" / "last.pt").read_bytes()
    )  # no shard files beside it
    trained = load_trained(bare)
    assert trained.model.head is None and trained.model.embed(torch.randn(2, 48, 5)).shape == (
        2,
        16,
    )


def test_resume_from_a_cut_matches_the_uninterrupted_run(
    world: Path, straight: Path, tmp_path: Path
) -> None:
    cut = train(tiny_config(world, tmp_path, *SAMPLED, f"train.max_steps={STEPS_PER_EPOCH + 3}"))
    assert [p.name for p in shards(cut)] == [
        f"last.head-{STEPS_PER_EPOCH + 3:07d}.rank0-of-1.pt"
    ]  # older pruned
    train(tiny_config(world, tmp_path, *SAMPLED), resume=cut)
    assert_same_weights(straight / "checkpoints" / "last.pt", cut / "checkpoints" / "last.pt")
    a, b = head_rows(straight), head_rows(cut)
    assert all(torch.equal(a[k], b[k]) for k in a)  # rows, Adam moments and per-row steps
    assert [h["loss"] for h in history(cut)] == [h["loss"] for h in history(straight)]


def test_resume_refuses_another_head_and_a_checkpoint_without_shards(
    world: Path, straight: Path
) -> None:
    with pytest.raises(CheckpointError, match="train.head=sampled, this run asks for full"):
        train(tiny_config(world, straight.parent, "train.val_every=0"), resume=straight)
    with pytest.raises(CheckpointError, match="train.extra_classes=0, this run asks for 7"):
        train(
            tiny_config(world, straight.parent, *SAMPLED, "train.extra_classes=7"), resume=straight
        )
    lone = straight.parent / "lone"
    (lone / "checkpoints").mkdir(parents=True)
    (lone / "config.yaml").write_text((straight / "config.yaml").read_text())
    (lone / "checkpoints" / "last.pt").write_bytes(
        (straight / "checkpoints" / "last.pt").read_bytes()
    )
    with pytest.raises(
        CheckpointError, match=r"shard files \['last.head-0000016.rank0-of-1.pt'\] are missing"
    ):
        train(tiny_config(world, straight.parent, *SAMPLED, "train.epochs=3"), resume=lone)


def test_sampled_head_needs_the_classification_objective() -> None:
    with pytest.raises(
        ConfigError, match="train.head=sampled is a class head.*train.objective=contrastive"
    ):
        load_config(None, ["train.head=sampled", "train.objective=contrastive"])
    with pytest.raises(ConfigError, match="train.extra_classes=5 pads the sampled head only"):
        load_config(None, ["train.extra_classes=5"])
    with pytest.raises(ConfigError, match="train.sample_rate"):
        load_config(None, ["train.head=sampled", "train.sample_rate=0"])


def test_extra_classes_pad_the_head_but_evaluation_sees_the_real_classes(
    tiny_world: Path, tmp_path: Path
) -> None:
    from placecell.evaluation.evaluate import evaluate_checkpoint

    cfg = tiny_config(
        tiny_world,
        tmp_path,
        "train.epochs=1",
        "augment.decimation=20",
        "augment.num_points=64",
        "train.batch_size=16",
        "train.val_every=0",
        "train.head=sampled",
        "train.extra_classes=3000",
        "model.head=cosface",
    )
    run = train(cfg)
    m = json.loads((run / "metrics.json").read_text())
    real = m["num_classes"]
    assert m["head"]["classes"] == real + 3000 and m["head"]["margin"] == "cosface"
    shard = torch.load(shards(run)[0], weights_only=True)
    assert shard["num_classes"] == real + 3000 and shard["rows"]["weight"].shape == (
        real + 3000,
        16,
    )
    assert int(shard["rows"]["step"][real:].max()) > 0  # the distractors were sampled as negatives
    trained = load_trained(run)
    assert trained.classes.num_classes == real and trained.model.head is None
    result = evaluate_checkpoint(run, out_dir=tmp_path / "eval")
    assert result["num_classes"] == real  # Recall@1% K is taken from the real classes only
    meta = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert meta["num_classes"] == real


def test_two_torchrun_ranks_train_sharded_and_one_rank_resumes_resharded(
    world: Path, tmp_path: Path
) -> None:
    cfg_file = tmp_path / "cfg.yaml"
    cfg_file.write_text(
        dump(tiny_config(world, tmp_path / "runs", "train.val_every=0", "train.epochs=2"))
    )
    torchrun(
        tmp_path,
        "train",
        "--config",
        str(cfg_file),
        "--head",
        "sampled",
        "--sample-rate",
        "0.5",
        "train.max_steps=5",
    )  # 4 steps per epoch with 2 ranks: stops in epoch 2
    run = (tmp_path / "runs" / "latest").resolve()
    ckpt = load_checkpoint(run)[1]
    assert ckpt["head"]["world_size"] == 2 and ckpt["step"] == 5
    two = [torch.load(p, weights_only=True) for p in shards(run)]
    assert [(s["class_start"], s["class_stop"]) for s in two] == [
        (0, two[0]["class_stop"]),
        (two[0]["class_stop"], two[0]["num_classes"]),
    ]
    before = head_rows(run)
    # one process continues the two-rank run: the shards are re-sharded into one
    one = train(
        load_config(
            run / "config.yaml", ["train.max_steps=null", "train.epochs=3", "train.threads=1"]
        ),
        resume=run,
    )
    m = json.loads((one / "metrics.json").read_text())
    assert (
        m["status"] == "finished"
        and m["world_size"] == 1
        and m["steps"] == 5 + (STEPS_PER_EPOCH - 1) + STEPS_PER_EPOCH
    )
    after = load_checkpoint(one)[1]
    assert after["head"]["world_size"] == 1 and [p.name for p in shards(one)] == [
        after["head"]["files"][0]
    ]
    rows = head_rows(one)
    assert rows["weight"].shape == before["weight"].shape and not torch.equal(
        rows["weight"], before["weight"]
    )
    assert int(rows["step"].min()) >= int(
        before["step"].min()
    )  # the saved per-row state was carried over
