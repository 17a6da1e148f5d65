"""``train.snapshot_every`` (step checkpoints + snapshots.jsonl) and
``train.max_minutes`` (a budget of training-loop time that survives a resume)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest
import torch

from helpers import STEPS_PER_EPOCH, make_loop_world, tiny_config
from placecell.errors import CheckpointError, ConfigError
from placecell.models.trained import load_checkpoint, load_trained
from placecell.training.loop import train
from placecell.training.optim import freeze_encoder
from placecell.training.snapshots import read_snapshots, record_snapshot, snapshot_path


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_loop_world(tmp_path_factory.mktemp("loop") / "world")


def metrics(run: Path) -> dict:
    return json.loads((run / "metrics.json").read_text())


def test_snapshots_every_n_steps_and_at_the_end(world: Path, tmp_path: Path) -> None:
    run = train(tiny_config(world, tmp_path, "train.snapshot_every=5", "train.val_every=0"))
    snaps = read_snapshots(run)
    total = 2 * STEPS_PER_EPOCH
    assert [s["step"] for s in snaps] == [
        0,
        5,
        10,
        15,
        total,
    ]  # the untrained model, every 5 steps, then the end of training
    assert [s["epoch"] for s in snaps] == [0, 1, 2, 2, 2]
    assert [s["samples"] for s in snaps] == [8 * s["step"] for s in snaps]  # batch 8, one process
    seconds = [s["train_seconds"] for s in snaps]
    assert seconds[0] == 0 and all(0 < a < b for a, b in itertools.pairwise(seconds[1:]))
    assert seconds[-1] <= metrics(run)["train_seconds"] + 1e-3
    for s in snaps:
        assert set(s) == {"step", "epoch", "samples", "train_seconds", "path"} and s[
            "path"
        ] == snapshot_path(s["step"])
        ckpt = load_checkpoint(run / s["path"])[1]
        assert ckpt["step"] == s["step"] and ckpt["train_seconds"] == pytest.approx(
            s["train_seconds"], abs=1e-3
        )
    trained = load_trained(run / snaps[0]["path"])
    assert trained.model.embed(torch.randn(2, 48, 5)).shape == (2, 16)
    last, final = (
        load_checkpoint(run)[1]["model"],
        load_checkpoint(run / snaps[-1]["path"])[1]["model"],
    )
    assert all(torch.equal(last[k], final[k]) for k in last)  # the end snapshot is the final model
    assert not list(run.glob(".*.tmp")) and not list((run / "checkpoints").glob(".*.tmp"))


def test_a_resumed_run_rewrites_the_lines_of_the_steps_it_redoes(tmp_path: Path) -> None:
    for step in (5, 10, 15):
        record_snapshot(
            tmp_path,
            {
                "step": step,
                "epoch": 1,
                "samples": step,
                "train_seconds": step / 10,
                "path": snapshot_path(step),
            },
        )
    record_snapshot(
        tmp_path,
        {"step": 10, "epoch": 1, "samples": 10, "train_seconds": 9.0, "path": snapshot_path(10)},
    )
    assert [(s["step"], s["train_seconds"]) for s in read_snapshots(tmp_path)] == [
        (5, 0.5),
        (10, 9.0),
    ]


def test_max_minutes_stops_and_a_resume_with_the_same_budget_does_no_more_steps(
    world: Path, tmp_path: Path
) -> None:
    budget = [
        "train.max_minutes=1e-6",
        "train.val_every=0",
        "train.snapshot_every=4",
    ]  # 60 µs: one step
    run = train(tiny_config(world, tmp_path, *budget))
    m = metrics(run)
    assert m["status"] == "stopped at train.max_minutes=1e-06" and m["steps"] == 1
    ckpt = load_checkpoint(run)[1]
    assert (
        ckpt["step"] == 1
        and ckpt["train_seconds"] > 60e-6
        and ckpt["train_seconds"] == m["train_seconds"]
    )
    # the untrained model, and the stop as the end of this training
    assert [s["step"] for s in read_snapshots(run)] == [0, 1]
    again = train(tiny_config(world, tmp_path, *budget), resume=run)
    m2 = metrics(again)
    assert again == run and m2["steps"] == 1 and m2["status"] == m["status"]
    assert (
        load_checkpoint(run)[1]["train_seconds"] == ckpt["train_seconds"]
    )  # the spent budget was carried over
    longer = train(
        tiny_config(world, tmp_path, "train.val_every=0", "train.max_minutes=10"), resume=run
    )
    m3 = metrics(longer)
    assert m3["status"] == "finished" and m3["steps"] == 2 * STEPS_PER_EPOCH
    assert m3["train_seconds"] > ckpt["train_seconds"]


def test_frozen_batchnorm_keeps_its_initial_statistics_and_trains_the_rest(
    world: Path, tmp_path: Path
) -> None:
    steps = ["train.max_steps=3", "train.val_every=0"]
    init = load_checkpoint(train(tiny_config(world, tmp_path / "a", "train.max_steps=0")))[1]
    frozen = load_checkpoint(
        train(tiny_config(world, tmp_path / "b", *steps, "train.batchnorm=frozen"))
    )[1]
    batch = load_checkpoint(train(tiny_config(world, tmp_path / "c", *steps)))[1]
    stats = [k for k in init["model"] if k.rsplit(".", 1)[-1] in ("running_mean", "running_var")]
    assert stats and all(torch.equal(frozen["model"][k], init["model"][k]) for k in stats)
    assert not any(torch.equal(batch["model"][k], init["model"][k]) for k in stats)
    affine = [k.replace("running_mean", "weight") for k in stats if k.endswith("running_mean")]
    assert all(not torch.equal(frozen["model"][k], init["model"][k]) for k in affine)  # γ trains
    weights = [k for k in init["model"] if k.endswith(".weight") and k not in affine]
    assert all(not torch.equal(frozen["model"][k], init["model"][k]) for k in weights)


def test_trainable_embedding_keeps_the_random_encoder_and_trains_its_last_layer(
    world: Path, tmp_path: Path
) -> None:
    init = load_checkpoint(train(tiny_config(world, tmp_path / "a", "train.max_steps=0")))[1]
    run = train(
        tiny_config(
            world,
            tmp_path / "b",
            "train.max_steps=3",
            "train.val_every=0",
            "train.trainable=embedding",
        )
    )
    got = load_checkpoint(run)[1]["model"]
    last = ("encoder.embedding.weight", "encoder.embedding.bias")
    kept = [k for k in init["model"] if k.startswith("encoder.") and k not in last]
    assert kept and all(torch.equal(got[k], init["model"][k]) for k in kept)  # weights and stats
    assert all(not torch.equal(got[k], init["model"][k]) for k in last)
    assert not torch.equal(got["head.weight"], init["model"]["head.weight"])
    assert load_checkpoint(run)[1]["config"]["train"]["trainable"] == "embedding"
    # it resumes with its own config and refuses one that trains other weights
    done = train(
        tiny_config(world, tmp_path / "b", "train.val_every=0", "train.trainable=embedding"),
        resume=run,
    )
    assert metrics(done)["status"] == "finished"
    with pytest.raises(CheckpointError, match="train.trainable=embedding, this run asks for all"):
        train(tiny_config(world, tmp_path / "b", "train.val_every=0"), resume=run)


def test_trainable_embedding_needs_a_last_linear_layer() -> None:
    with pytest.raises(ConfigError, match="train.trainable.*linear `embedding`.*trainable=all"):
        freeze_encoder(torch.nn.Sequential(torch.nn.Linear(3, 4)))


def test_max_steps_zero_saves_the_untrained_model(world: Path, tmp_path: Path) -> None:
    run = train(tiny_config(world, tmp_path, "train.max_steps=0", "train.val_every=0"))
    m = metrics(run)
    assert m["status"] == "stopped at train.max_steps=0" and m["steps"] == 0
    state = load_checkpoint(run)[1]["model"]
    norms = [k.removesuffix(".running_mean") for k in state if k.endswith(".running_mean")]
    assert norms  # no batch went through: every BatchNorm still holds its initial statistics
    for k in norms:
        assert torch.equal(state[f"{k}.running_mean"], torch.zeros_like(state[f"{k}.running_mean"]))
        assert torch.equal(state[f"{k}.running_var"], torch.ones_like(state[f"{k}.running_var"]))
    one = load_checkpoint(train(tiny_config(world, tmp_path / "one", "train.max_steps=1")))[1]
    assert not all(torch.equal(state[k], one["model"][k]) for k in state)
    assert load_trained(run).model.embed(torch.randn(2, 48, 5)).shape == (2, 16)
