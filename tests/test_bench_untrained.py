"""``bench/bench_untrained.py``: the standardised variant really standardises the embedding, and
the BatchNorm statistics it lends reach only the named group."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from helpers import make_loop_world, tiny_config
from placecell.training.loop import train

_PATH = Path(__file__).resolve().parents[1] / "bench" / "bench_untrained.py"
_SPEC = importlib.util.spec_from_file_location("bench_untrained", _PATH)
assert _SPEC and _SPEC.loader
bench = importlib.util.module_from_spec(_SPEC)
sys.modules["bench_untrained"] = bench
_SPEC.loader.exec_module(bench)


def test_standardised_embeddings_have_zero_mean_unit_std_and_statistics_are_lent_by_group(
    tmp_path: Path,
) -> None:
    world = make_loop_world(tmp_path / "world")
    runs = tmp_path / "runs"
    untrained = train(tiny_config(world, runs, "train.max_steps=0", "run.name=u"))
    tracked = train(tiny_config(world, runs, "train.epochs=1", "train.val_every=0", "run.name=t"))
    path = untrained / "checkpoints" / "last.pt"
    stats, mu, sd = bench.spread(path)
    assert stats["scans"] > 0 and 0 < stats["mean_cosine_to_mean"] <= 1

    ckpt = torch.load(path, weights_only=False)
    out = tmp_path / "std.pt"
    torch.save(bench.standardised(ckpt, mu, sd), out)
    e = bench.raw_embeddings(out)
    assert torch.allclose(e.mean(0), torch.zeros(e.shape[1], dtype=e.dtype), atol=1e-3)
    assert torch.allclose(e.std(0), torch.ones(e.shape[1], dtype=e.dtype), atol=1e-3)

    donor = torch.load(tracked / "checkpoints" / "last.pt", weights_only=False)
    lent = bench.with_statistics(ckpt, donor, "L0")["model"]
    for key, value in lent.items():
        if key.endswith("running_var"):
            source = donor if ".levels.0." in key else ckpt
            assert torch.equal(value, source["model"][key]), key
    assert any(
        not torch.equal(ckpt["model"][k], donor["model"][k]) for k in lent if ".levels.0." in k
    )


def test_a_model_with_the_embedding_neck_is_refused(tmp_path: Path) -> None:
    world = make_loop_world(tmp_path / "world")
    run = train(tiny_config(world, tmp_path / "runs", "train.max_steps=0", "model.neck=batchnorm"))
    with pytest.raises(SystemExit, match="model.neck=none"):
        bench.raw_embeddings(run / "checkpoints" / "last.pt")
