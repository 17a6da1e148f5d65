"""Multi-process training: ``torchrun --nproc_per_node 2`` on CPU (gloo) for a few steps."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers import make_loop_world, tiny_config, torchrun
from placecell.config import dump
from placecell.models.trained import load_checkpoint, load_trained


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A two-process run of 2 epochs on a world with one
    non-finite scan: (tmp, config file, run folder)."""
    tmp = tmp_path_factory.mktemp("ddp")
    world = make_loop_world(tmp / "world")
    bad = np.load(world / "loop-b_1_05.npy")
    bad[0, 1] = np.inf
    np.save(world / "loop-b_1_05.npy", bad)  # every epoch one rank or the other draws it
    cfg_file = tmp / "cfg.yaml"
    cfg_file.write_text(dump(tiny_config(world, tmp / "runs", "train.log_every=1")))
    out = torchrun(tmp, "train", "--config", str(cfg_file), fresh=tmp / "runs")
    assert out.count("run folder:") == 1  # rank 0 speaks for the job
    runs = [p for p in (tmp / "runs").iterdir() if p.name != "latest"]
    assert len(runs) == 1  # only rank 0 created a folder
    return tmp, cfg_file, runs[0]


def test_torchrun_two_processes_train_and_rank0_writes(ddp_run: tuple[Path, Path, Path]) -> None:
    run = ddp_run[2]
    m = json.loads((run / "metrics.json").read_text())
    assert m["world_size"] == 2 and m["status"] == "finished"
    assert m["steps_per_epoch"] == 4 and m["steps"] == 8  # 64 scans / 2 ranks / batch 8
    assert (
        m["load_failures"]["count"] == 2
    )  # one draw per epoch, counted from whichever rank met it
    assert all(h["val"]["n_queries"] > 0 for h in m["history"])
    assert "on cpu × 2" in (run / "train.log").read_text()
    ckpt = load_checkpoint(run)[1]
    assert (
        ckpt["epoch"] == 2 and ckpt["step"] == 8 and len(ckpt["rng"]) == 2
    )  # every rank's RNG state
    trained = load_trained(run / "checkpoints" / "best.pt")
    assert trained.model.embed(torch.randn(2, 48, 5)).shape == (2, 16)
    assert not any(
        k.startswith("module.") for k in ckpt["model"]
    )  # saved unwrapped: loads without DDP


@pytest.mark.slow
def test_torchrun_resume_mid_epoch_matches_the_uninterrupted_run(
    ddp_run: tuple[Path, Path, Path],
) -> None:
    tmp, cfg_file, run = ddp_run
    torchrun(tmp, "train", "--config", str(cfg_file), "train.max_steps=6", "run.name=cut")
    cut = next((tmp / "runs").glob("cut-*"))
    assert load_checkpoint(cut)[1]["epoch_step"] == 2  # stopped inside epoch 2
    torchrun(tmp, "train", "--resume", str(cut), "train.max_steps=null")
    a, b = load_checkpoint(run)[1]["model"], load_checkpoint(cut)[1]["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
