"""What the test modules share: the one tiny training configuration, the loop world it trains on,
checkpoint comparisons, the torchrun launcher, the Partial FC reference and the Oxford fixture.

A plain module, not a test module: test modules import from here, never from one another.

``TINY`` is the suite's only tiny training configuration. Every test that trains derives its
settings from it (``tiny_overrides``, ``tiny_config``, ``tiny_model``) and states its own changes
as explicit overrides on top.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from placecell.config import Config, ModelConfig, load_config
from placecell.data import oxford
from placecell.evaluation import oxford_protocol
from placecell.losses import MaskedCrossEntropy
from placecell.models.trained import load_checkpoint

# the tiny training configuration --------------------------------------------------------------

TINY = [
    "model.preset=lite",
    "model.embedding_dim=16",
    "model.fc_widths=[16]",
    "model.levels=[{centroids: 16, radius: 4.0, neighbours: 8, widths: [16]}, "
    "{centroids: null, radius: 70.0, widths: [16]}]",
    "augment.decimation=2",
    "augment.num_points=48",
    "train.batch_size=8",
    "train.workers=0",
    "train.threads=1",
    "train.epochs=2",
    "train.log_every=2",
    "eval.batch_size=32",
    "train.device=cpu",
]

STEPS_PER_EPOCH = 8  # TINY on make_loop_world: 72 scans → 64 training scans → 8 batches of 8


def override_key(override: str) -> str:
    """``"train.epochs=1"`` → ``"train.epochs"``."""
    return override.partition("=")[0]


def tiny_overrides(*changes: str, without: tuple[str, ...] = ()) -> list[str]:
    """TINY with each change in place of TINY's own setting of that key, and the keys ``without``
    left out (for a command that sets them itself).

    The changes come last, in their order, so every key appears once: what a study command records
    of its overrides reads as the test wrote it.
    """
    replaced = {override_key(c) for c in changes} | set(without)
    return [o for o in TINY if override_key(o) not in replaced] + list(changes)


def tiny_config(dataroot: Path, runs: Path, *extra: str) -> Config:
    """TINY training on ``dataroot`` into ``runs``; ``extra`` overrides come last, so they win."""
    return load_config(None, [*TINY, f"data.dataroot={dataroot}", f"run.runs_dir={runs}", *extra])


def tiny_model(*changes: str) -> ModelConfig:
    """TINY's model section (with ``changes``), for tests that build a model without training."""
    return load_config(None, tiny_overrides(*changes)).model


# the loop world ---------------------------------------------------------------------------------


def make_loop_world(
    root: Path, laps: int = 3, per_lap: int = 12, points: int = 160, seed: int = 0
) -> Path:
    """A folder dataset (real .npy scans + poses.csv): two maps, each a 6 m-radius loop driven
    ``laps`` times, so the later (validation) scans revisit training cells. Each scan sees its
    map's landmarks from its own pose, so the scans of one place look alike."""
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rows, t = ["file,timestamp,x,y,yaw,map"], 0
    for m, name in enumerate(("loop-a", "loop-b")):
        landmarks = rng.uniform(-30, 30, size=(40, 3)).astype(np.float32)
        for lap in range(laps):
            for i in range(per_lap):
                a = 2 * math.pi * i / per_lap
                x, y = 6 * math.cos(a), 6 * math.sin(a)
                local = landmarks[rng.integers(0, 40, points)] + rng.normal(
                    0, 0.3, (points, 3)
                ).astype(np.float32)
                local[:, :2] -= np.array([x, y], dtype=np.float32)
                cloud = np.concatenate(
                    [local, rng.uniform(0, 255, (points, 1)).astype(np.float32)], axis=1
                )
                np.save(root / f"{name}_{lap}_{i:02d}.npy", cloud)
                rows.append(
                    f"{name}_{lap}_{i:02d}.npy,{t},{x + 100 * m:.3f},{y:.3f},{a:.3f},{name}"
                )
                t += 1_000_000
    (root / "poses.csv").write_text("\n".join(rows) + "\n")
    return root


# runs and checkpoints ---------------------------------------------------------------------------


def weights(ckpt: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(ckpt)[1]["model"]


def assert_same_weights(a: Path, b: Path) -> None:
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    different = [k for k in wa if not torch.equal(wa[k], wb[k])]
    assert not different, f"weights differ: {different[:5]}"


def history(run: Path) -> list[dict]:
    return json.loads((run / "metrics.json").read_text())["history"]


# torchrun ---------------------------------------------------------------------------------------

LAUNCHER = "import sys\nfrom placecell.cli import main\nsys.argv[0] = 'placecell'\nmain()\n"


# gloo's worker threads can abort a rank while the process group is torn down (std::terminate on a
# joinable thread, SIGABRT), now and then on these CPUs after the work itself is done; the
# launch is then tried once more from a clean slate, and any other failure fails at once
GLOO_TEARDOWN_ABORT = "terminate called without an active exception"


def launch_two_ranks(
    script: Path, *args: str, env: dict, cwd: Path | None = None, fresh: Path | None = None
) -> str:
    """``torchrun --standalone --nproc_per_node 2 SCRIPT ARGS``: stdout, or a failure with the
    logs; ``fresh`` (a folder the launch creates) is removed before the one retry."""
    exe = shutil.which("torchrun", path=str(Path(sys.executable).parent)) or "torchrun"
    for attempt in range(2):
        proc = subprocess.run(
            [exe, "--standalone", "--nproc_per_node", "2", str(script), *args],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            cwd=cwd,
        )
        if proc.returncode == 0 or attempt or GLOO_TEARDOWN_ABORT not in proc.stderr:
            break
        if fresh is not None:
            shutil.rmtree(fresh, ignore_errors=True)
    # both ranks exited cleanly
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


def torchrun(tmp_path: Path, *args: str, fresh: Path | None = None) -> str:
    """``placecell ARGS`` on two torchrun ranks (see :func:`launch_two_ranks`)."""
    launcher = tmp_path / "launch.py"
    launcher.write_text(LAUNCHER)
    env = {**os.environ, "PLACECELL_QUIET": "1", "OMP_NUM_THREADS": "1"}
    return launch_two_ranks(launcher, *args, env=env, cwd=tmp_path, fresh=fresh)


# Partial FC -------------------------------------------------------------------------------------


def restricted_reference(weight, bias, nb, class_ids, emb, labels, margin):
    """MaskedCrossEntropy over only the classes ``class_ids`` (the sample), its table remapped."""
    class_ids = torch.as_tensor(class_ids).sort().values
    pos = torch.full((weight.shape[0],), -1, dtype=torch.long)
    pos[class_ids] = torch.arange(len(class_ids))
    sub_nb = torch.as_tensor(nb, dtype=torch.long)[class_ids]
    sub_nb = torch.where(sub_nb >= 0, pos[sub_nb.clamp(min=0)], -1)
    w = weight[class_ids].detach().clone().requires_grad_()
    e = emb.detach().clone().requires_grad_()
    if margin == "none":
        b = bias[class_ids].detach().clone().requires_grad_()
        z = torch.nn.functional.linear(e, w, b)
    else:
        z = torch.nn.functional.linear(
            torch.nn.functional.normalize(e), torch.nn.functional.normalize(w)
        )
    loss = MaskedCrossEntropy(sub_nb, margin=margin)(z, pos[labels])
    loss.backward()
    return loss, e.grad, w.grad, class_ids


# the Oxford benchmark_datasets fixture ----------------------------------------------------------

OXFORD_RUNS = ("2014-05-19-13-20-57", "2014-06-24-14-47-45", "2014-11-14-16-34-33")
OXFORD_PLACES = 30  # submaps 10 m apart along northing, from 203 m south of test region 1's centre
OXFORD_NORTH0 = oxford_protocol.TEST_REGIONS[0][0] - 203.0
OXFORD_EAST0 = oxford_protocol.TEST_REGIONS[0][1]


def oxford_place_points(place: int, run: int) -> np.ndarray:
    """4096 normalised points: the place's own structure (seeded by place) plus per-run noise."""
    base = np.random.default_rng(place).uniform(-1, 1, (4096, 3))
    base[:, 2] = (
        np.abs(base[:, 2]) * np.random.default_rng(place + 100).uniform(0.1, 1.0, 4096) - 0.5
    )
    noisy = base + np.random.default_rng(1000 * run + place).normal(0, 0.003, base.shape)
    return np.clip(noisy, -1, 1)[np.random.default_rng(run).permutation(4096)]


def write_benchmark(
    root: Path, runs: tuple[str, ...] = OXFORD_RUNS, n: int = OXFORD_PLACES
) -> Path:
    """benchmark_datasets/oxford/<run>/{pointcloud_20m/<ts>.bin, pointcloud_locations_20m.csv}."""
    for r, run in enumerate(runs):
        d = root / "benchmark_datasets" / "oxford" / run
        (d / oxford.POINTS_DIR).mkdir(parents=True)
        lines = ["timestamp,northing,easting"]
        for i in range(n):
            ts = 1400000000000000 + r * 10**10 + i * 2_000_000
            north, east = OXFORD_NORTH0 + 10.0 * i + 0.5 * r, OXFORD_EAST0 + 1.5 * r
            oxford_place_points(i, r).astype("<f8").tofile(d / oxford.POINTS_DIR / f"{ts}.bin")
            lines.append(f"{ts},{north!r},{east!r}")
        (d / oxford.LOCATIONS_CSV).write_text("\n".join(lines) + "\n")
    return root / "benchmark_datasets"
