"""Training end to end on a tiny folder dataset: run folder, determinism, exact resume, refusals,
bad scans, and a run killed with SIGKILL that resumes from ``last.pt``."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import (
    STEPS_PER_EPOCH,
    assert_same_weights,
    history,
    make_loop_world,
    tiny_config,
    weights,
)
from placecell.config import dump, load_config
from placecell.errors import CheckpointError, ConfigError
from placecell.models.trained import load_checkpoint, load_trained
from placecell.training.loop import train


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_loop_world(tmp_path_factory.mktemp("loop") / "world")


@pytest.fixture(scope="module")
def straight(world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two epochs without interruption: the reference for the resume tests."""
    return train(tiny_config(world, tmp_path_factory.mktemp("runs"), "run.name=straight"))


def test_run_folder_holds_everything(straight: Path) -> None:
    assert straight.name.startswith("straight-")
    assert (straight.parent / "latest").resolve() == straight.resolve()
    for name in (
        "config.yaml",
        "train.log",
        "metrics.json",
        "metrics.md",
        "checkpoints/last.pt",
        "checkpoints/best.pt",
    ):
        assert (straight / name).is_file(), name
    assert list((straight / "tb").glob("events.out.tfevents.*"))
    assert (
        load_config(straight / "config.yaml").run.name == "straight"
    )  # the resolved config reads back
    m = json.loads((straight / "metrics.json").read_text())
    assert m["status"] == "finished" and m["epochs_done"] == 2 and m["steps"] == 2 * STEPS_PER_EPOCH
    assert m["train_scans"] == 64 and m["num_classes"] > 1 and m["load_failures"]["count"] == 0
    assert [h["epoch"] for h in m["history"]] == [1, 2]
    for h in m["history"]:
        assert math.isfinite(h["loss"]) and 0 <= h["accuracy"] <= 1 and h["samples_per_s"] > 0
        assert h["val"]["n_queries"] > 0 and 0 <= h["val"]["recall@1/18m"] <= 1  # validation ran
    assert m["best"]["metric"] == "recall@1/18m" and m["best"]["epoch"] in (1, 2)
    ckpt = load_checkpoint(straight / "checkpoints" / "last.pt")[1]
    assert ckpt["epoch"] == 2 and ckpt["epoch_step"] == 0 and ckpt["step"] == 2 * STEPS_PER_EPOCH
    assert len(ckpt["rng"]) == 1 and set(ckpt["rng"][0]) >= {
        "python",
        "numpy",
        "torch",
    }  # one state per rank
    assert ckpt["class_checksum"] == ckpt["classes"]["checksum"]
    assert "step 16: loss" in (straight / "train.log").read_text()


def test_checkpoint_gives_a_model_that_embeds(straight: Path) -> None:
    trained = load_trained(straight / "checkpoints" / "best.pt")
    assert (
        trained.classes.num_classes
        == json.loads((straight / "metrics.json").read_text())["num_classes"]
    )
    emb = trained.model.embed(torch.randn(3, 48, 5))
    assert emb.shape == (3, 16) and torch.allclose(emb.norm(dim=1), torch.ones(3), atol=1e-5)


def test_same_seed_same_weights_with_any_worker_count(
    world: Path, straight: Path, tmp_path: Path
) -> None:
    again = train(tiny_config(world, tmp_path, "train.workers=2"))
    assert_same_weights(straight / "checkpoints" / "last.pt", again / "checkpoints" / "last.pt")
    assert [h["loss"] for h in history(again)] == [h["loss"] for h in history(straight)]
    other = train(
        tiny_config(world, tmp_path, "train.seed=1", "train.epochs=1", "train.val_every=0")
    )
    assert not torch.equal(
        weights(other / "checkpoints" / "last.pt")["head.weight"],
        weights(straight / "checkpoints" / "last.pt")["head.weight"],
    )
    assert json.loads((other / "metrics.json").read_text())["best"]["metric"].startswith(
        "last epoch"
    )


@pytest.mark.parametrize(
    "stop_at", [STEPS_PER_EPOCH, STEPS_PER_EPOCH + 3], ids=["epoch-end", "mid-epoch"]
)
def test_resume_matches_an_uninterrupted_run(
    world: Path, straight: Path, tmp_path: Path, stop_at: int
) -> None:
    run = train(tiny_config(world, tmp_path, f"train.max_steps={stop_at}"))
    ckpt = load_checkpoint(run)[1]
    assert ckpt["step"] == stop_at and ckpt["epoch_step"] == stop_at % STEPS_PER_EPOCH
    assert json.loads((run / "metrics.json").read_text())["status"].startswith(
        "stopped at train.max_steps"
    )
    resumed = train(tiny_config(world, tmp_path), resume=run)
    assert resumed == run  # the run continues in its own folder
    assert_same_weights(straight / "checkpoints" / "last.pt", run / "checkpoints" / "last.pt")
    assert [h["loss"] for h in history(run)] == [h["loss"] for h in history(straight)]
    assert f"resumed from {run / 'checkpoints' / 'last.pt'}" in (run / "train.log").read_text()


def test_resume_refuses_another_model_or_class_set(world: Path, straight: Path) -> None:
    with pytest.raises(
        CheckpointError, match=r"another model \(model.embedding_dim: 16 in the checkpoint, 32 now"
    ):
        train(tiny_config(world, straight.parent, "model.embedding_dim=32"), resume=straight)
    with pytest.raises(CheckpointError, match="another class set"):
        train(tiny_config(world, straight.parent, "data.cell_size=2.0"), resume=straight)
    junk = straight.parent / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read the checkpoint"):
        train(tiny_config(world, straight.parent), resume=junk)


def test_batch_larger_than_the_data_fails_before_training(world: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="train.batch_size"):
        train(tiny_config(world, tmp_path, "train.batch_size=100"))
    assert not (tmp_path / "latest").exists()  # nothing was written


def test_bad_scans_are_counted_replaced_and_reported(world: Path, tmp_path: Path) -> None:
    bad_world = tmp_path / "world"
    shutil.copytree(world, bad_world)
    nan = np.load(bad_world / "loop-a_0_03.npy")
    nan[5, 0] = np.nan
    np.save(bad_world / "loop-a_0_03.npy", nan)  # fails only when loaded (a training scan)
    (bad_world / "loop-a_0_04.npy").unlink()  # fails the listing check
    run = train(tiny_config(bad_world, tmp_path / "runs", "train.epochs=1", "train.val_every=0"))
    m = json.loads((run / "metrics.json").read_text())
    assert m["listing_problems"]["count"] == 1 and "loop-a_0_04" in json.dumps(
        m["listing_problems"]
    )
    assert m["train_scans"] == 63
    fails = m["load_failures"]
    assert (
        fails["count"] == 1
        and fails["scans_affected"] == 1
        and "loop-a_0_03" in fails["scans"][0]["path"]
    )
    assert "failed to load" in (run / "train.log").read_text()
    assert m["steps"] == 7  # the epoch ran in full: the bad sample was replaced, not dropped


def test_sigkill_mid_epoch_resumes_from_last(world: Path, straight: Path, tmp_path: Path) -> None:
    cfg = tiny_config(world, tmp_path, "train.log_every=1")
    cfg_file = tmp_path / "cfg.yaml"
    cfg_file.write_text(dump(cfg))
    code = (
        "import sys; from placecell.cli import main; "
        "sys.argv = ['placecell'] + sys.argv[1:]; main()"
    )
    env = {**os.environ, "PLACECELL_QUIET": "1", "OMP_NUM_THREADS": "1"}
    err = tmp_path / "stderr.txt"
    with open(err, "w") as err_file:
        proc = subprocess.Popen(
            [sys.executable, "-c", code, "train", "--config", str(cfg_file)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=err_file,
        )
    log = None
    deadline = time.monotonic() + 120
    try:
        while log is None and time.monotonic() < deadline:
            logs = list(tmp_path.glob("train-*/train.log"))
            if logs and f"step {STEPS_PER_EPOCH + 2}:" in logs[0].read_text():  # inside epoch 2
                log = logs[0]
            elif proc.poll() is not None:
                break
            time.sleep(0.005)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert log is not None, f"training never reached epoch 2: {err.read_text()[-2000:]}"
    run = log.parent
    done = log.read_text().count(" done: loss")  # epochs finished before the kill
    ckpt = load_checkpoint(run)[1]
    assert (
        ckpt["epoch"] == done >= 1 and ckpt["epoch_step"] == 0
    )  # at most the epoch in progress is lost
    train(load_config(run / "config.yaml"), resume=run)
    assert_same_weights(straight / "checkpoints" / "last.pt", run / "checkpoints" / "last.pt")


def test_train_cli_prints_the_run_folder(world: Path, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from placecell.cli import app

    cfg_file = tmp_path / "cfg.yaml"
    cfg_file.write_text(dump(tiny_config(world, tmp_path / "runs")))
    res = CliRunner().invoke(
        app, ["train", "--config", str(cfg_file), "train.epochs=1", "train.val_every=0"]
    )
    assert res.exit_code == 0, res.output
    run = (tmp_path / "runs" / "latest").resolve()
    assert f"run folder: {run}" in res.output
    res = CliRunner().invoke(
        app, ["train", "--resume", str(run), "train.epochs=2", "train.val_every=0"]
    )
    assert res.exit_code == 0, res.output
    assert (
        load_checkpoint(run)[1]["epoch"] == 2 and load_config(run / "config.yaml").train.epochs == 2
    )


def test_trains_on_the_simulated_nuscenes_world(tiny_world: Path, tmp_path: Path) -> None:
    cfg = tiny_config(
        tiny_world,
        tmp_path,
        "train.epochs=1",
        "augment.decimation=20",
        "augment.num_points=64",
        "train.batch_size=16",
    )
    run = train(cfg)
    m = json.loads((run / "metrics.json").read_text())
    assert (
        m["status"] == "finished" and m["train_scans"] > 0 and m["steps"] == m["train_scans"] // 16
    )
    assert m["load_failures"]["count"] == 0 and m["listing_problems"]["count"] == 0
    val = m["history"][0][
        "val"
    ]  # the tiny world may have no matched val query: recall is then null
    assert val["n_queries"] >= 0 and (val["recall@1/18m"] is None or 0 <= val["recall@1/18m"] <= 1)
    assert load_trained(run).classes.num_classes == m["num_classes"]
