"""The sample-efficient recipe's parts: coarser cell levels, soft neighbour targets and the
class decoders' own optimiser; each equal to the paper's loss where it should be."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from helpers import assert_same_weights, history, make_loop_world, tiny_config
from placecell.config import load_config
from placecell.data.base import ScanRecord
from placecell.errors import ConfigError
from placecell.losses import MaskedCrossEntropy, SoftNeighbourCrossEntropy, gaussian_weights
from placecell.models import build_model
from placecell.models.partial_fc import PartialFCHead, RowAdam, RowSGD
from placecell.models.trained import load_checkpoint
from placecell.places.labels import ClassSpace
from placecell.studies.recipes import PAPER
from placecell.training.levels import build_levels
from placecell.training.loop import train
from placecell.training.optim import build_optimizers, build_row_optimizer
from placecell.training.setup import build_objective


def _records(n: int = 300, seed: int = 0) -> list[ScanRecord]:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-40, 40, (n, 2))
    maps = rng.choice(["a", "b"], n)
    return [
        ScanRecord(f"t{i}", str(m), "s", i, float(x), float(y), 0.0, Path(f"{i}.bin"))
        for i, ((x, y), m) in enumerate(zip(xy, maps))
    ]


@pytest.mark.parametrize("factor", [2, 4, 16])
def test_coarse_levels_follow_phi(factor):
    recs = _records()
    fine = ClassSpace.from_records(recs, 1.0)
    coarse, parents = fine.coarsen(factor)
    direct = ClassSpace.from_records(recs, float(factor))
    assert coarse == direct  # the same cells in the same lexicographic order
    assert np.array_equal(parents[fine.class_ids(recs)], direct.class_ids(recs))
    with pytest.raises(ValueError, match="whole number"):
        fine.coarsen(2.5)


def _soft(classes: ClassSpace, sigma: float, radius: int = 2) -> SoftNeighbourCrossEntropy:
    nb = classes.neighbour_table(radius)
    centres = classes.centre(range(classes.num_classes))
    return SoftNeighbourCrossEntropy(nb, gaussian_weights(nb, centres, sigma))


def test_soft_targets_sum_to_one_and_fall_with_distance():
    classes = ClassSpace.from_records(_records(2000), 1.0)
    loss = _soft(classes, sigma=1.0)
    t = torch.arange(50)
    cols, mass = loss.targets(t)
    assert torch.allclose(mass.sum(1), torch.ones(50))
    assert torch.all(mass[:, 0] >= mass[:, 1:].max(1).values)  # the own cell weighs most
    centres = torch.from_numpy(classes.centre(range(classes.num_classes)))
    d = (centres[cols] - centres[t][:, None]).norm(dim=-1)
    real = torch.cat([torch.ones(50, 1, dtype=torch.bool), loss.neighbours[t] >= 0], 1)
    ratio = mass[:, 1:][real[:, 1:]] / mass[:, :1].expand(-1, cols.shape[1] - 1)[real[:, 1:]]
    assert torch.allclose(ratio, torch.exp(-(d[:, 1:][real[:, 1:]] ** 2) / 2).float(), atol=1e-5)


def test_soft_targets_with_a_tiny_sigma_are_the_plain_cross_entropy():
    classes = ClassSpace.from_records(_records(), 1.0)
    z, t = torch.randn(16, classes.num_classes), torch.randint(0, classes.num_classes, (16,))
    soft = _soft(classes, sigma=1e-3)(z, t)
    assert torch.allclose(soft, F.cross_entropy(z, t), atol=1e-6)
    assert torch.allclose(MaskedCrossEntropy(classes.neighbour_table(0))(z, t), soft, atol=1e-6)


def test_levels_add_their_weighted_losses():
    recs = _records()
    fine = ClassSpace.from_records(recs, 1.0)
    base = load_config("lite", ["model.embedding_dim=16", "loss.levels=[]"])
    with_levels = load_config(
        "lite",
        ["model.embedding_dim=16", "loss.levels=[{cell_size: 4, weight: 0.5}, {cell_size: 16}]"],
    )
    plain = build_objective(base, fine, 16)
    multi = build_objective(with_levels, fine, 16)
    assert plain.levels is None and multi.levels.sizes() == [
        fine.coarsen(4)[0].num_classes,
        fine.coarsen(16)[0].num_classes,
    ]
    model = build_model(base.model, fine.num_classes, seed=0)
    emb = torch.nn.functional.normalize(torch.randn(8, 16), dim=-1)
    labels = torch.from_numpy(fine.class_ids(recs[:8]))
    fine_loss = plain.criterion(model.head(emb), labels)
    lv = multi.levels.levels
    expected = fine_loss + 0.5 * lv[0].criterion(lv[0].decoder(emb), lv[0].parents[labels])
    expected = expected + lv[1].criterion(lv[1].decoder(emb), lv[1].parents[labels])
    got = multi.criterion(model.head(emb), labels) + multi.levels(emb, labels)
    assert torch.allclose(got, expected)
    zero = load_config(
        "lite", ["model.embedding_dim=16", "loss.levels=[{cell_size: 4, weight: 0}]"]
    )
    levels = build_levels(zero, fine, 16)
    assert float(levels(emb, labels).detach()) == 0.0
    with pytest.raises(ConfigError, match="whole multiple"):
        load_config("lite", ["loss.levels=[{cell_size: 2.5}]"])


def test_head_optimiser_groups():
    recs = _records()
    fine = ClassSpace.from_records(recs, 1.0)
    cfg = load_config("lite", [*PAPER, "model.embedding_dim=16"])
    model = build_model(cfg.model, fine.num_classes, seed=0)
    opt, head_opt = build_optimizers(model, None, cfg.train)
    assert head_opt is None and len(opt.param_groups) == 1  # the paper recipe: one group
    assert [id(p) for p in opt.param_groups[0]["params"]] == [id(p) for p in model.parameters()]
    cfg = load_config("lite", [*PAPER, "train.head_lr=0.01", "train.head_weight_decay=0"])
    opt, head_opt = build_optimizers(model, None, cfg.train)
    assert head_opt is None and [g["lr"] for g in opt.param_groups] == [cfg.train.lr, 0.01]
    assert {id(p) for p in opt.param_groups[1]["params"]} == {
        id(p) for p in model.head.parameters()
    }
    cfg = load_config("lite")  # the default since the learning study: the decoders on SGD
    opt, head_opt = build_optimizers(model, None, cfg.train)
    assert isinstance(head_opt, torch.optim.SGD) and head_opt.defaults["momentum"] == 0.9
    assert head_opt.defaults["lr"] == 3.0 and head_opt.defaults["weight_decay"] == 0.0005
    assert not {id(p) for p in model.head.parameters()} & {
        id(p) for g in opt.param_groups for p in g["params"]
    }


def test_the_sampled_heads_rows_follow_the_head_settings():
    """The sampled head's rows train like the dense decoder: the same optimiser kind, lr and
    weight decay, so that the two heads differ only in which rows a step touches."""

    def head() -> PartialFCHead:  # one row optimiser per head
        return PartialFCHead(8, 20, neighbours=torch.full((20, 0), -1), sample_rate=0.5, seed=0)

    row = build_row_optimizer(head(), load_config("lite").train)  # decoders on SGD at lr 3.0
    assert isinstance(row, RowSGD)
    assert row.defaults["lr"] == 3.0 and row.defaults["momentum"] == 0.9
    assert row.defaults["weight_decay"] == 0.0005
    row = build_row_optimizer(head(), load_config("lite", PAPER).train)  # one Adam at train.lr
    assert isinstance(row, RowAdam) and row.defaults["lr"] == 0.001
    cfg = load_config("lite", [*PAPER, "train.head_lr=0.01", "train.optimizer=adamw"]).train
    row = build_row_optimizer(head(), cfg)
    assert isinstance(row, RowAdam) and row.defaults["lr"] == 0.01 and row.defaults["decoupled"]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_loop_world(tmp_path_factory.mktemp("loop") / "world")


RECIPE = (
    "loss.levels=[{cell_size: 4, weight: 0.5}]",
    "loss.targets=soft",
    "loss.sigma=1.5",
    "train.head_optimizer=sgd",
    "train.head_lr=0.05",
)


def test_the_recipe_trains_and_resumes_exactly(world: Path, tmp_path: Path):
    straight = train(tiny_config(world, tmp_path / "a", *RECIPE))
    losses = [h["loss"] for h in history(straight)]
    assert all(np.isfinite(losses))
    fines = [h["fine_loss"] for h in history(straight)]  # the 1 m term alone, logged beside
    assert all(0 < f < total for f, total in zip(fines, losses))
    ckpt = load_checkpoint(straight)[1]
    assert "levels" in ckpt and "head_optimizer" in ckpt
    run = train(tiny_config(world, tmp_path / "b", *RECIPE, "train.max_steps=5"))
    train(tiny_config(world, tmp_path / "b", *RECIPE), resume=run)
    assert_same_weights(straight / "checkpoints" / "last.pt", run / "checkpoints" / "last.pt")
    assert [h["loss"] for h in history(run)] == losses
    assert [h["fine_loss"] for h in history(run)] == fines
    plain = train(tiny_config(world, tmp_path / "c", "loss.levels=[]", "train.epochs=1"))
    assert "fine_loss" not in history(plain)[0]  # no levels: the loss is the 1 m term
