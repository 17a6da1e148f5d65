"""Objectives, batch samplers, views and optimiser options, each on small hand-made inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DistributedSampler

from helpers import tiny_model
from placecell.config import AugmentConfig, ModelConfig, load_config
from placecell.errors import ConfigError
from placecell.models import build_model
from placecell.models.views import PointView, RangeImageView, make_view
from placecell.training.data import Batch
from placecell.training.objectives import (
    ClassificationObjective,
    ContrastiveConfig,
    ContrastiveObjective,
    ProximityBatchHardMiner,
    proximity_masks,
)
from placecell.training.optim import build_optimizer
from placecell.training.samplers import PlaceBatches, ShuffledBatches


def positions(xy: list[tuple[float, float]], maps: list[int]) -> torch.Tensor:
    return torch.tensor([[x, y, m] for (x, y), m in zip(xy, maps)], dtype=torch.float64)


def test_proximity_masks_leave_the_band_between_the_radii_out() -> None:
    p = positions([(0, 0), (9.9, 0), (10.1, 0), (25.1, 0), (0, 0)], [0, 0, 0, 0, 1])
    pos, neg = proximity_masks(p, 10.0, 25.0)
    assert pos[0].tolist() == [
        False,
        True,
        False,
        False,
        False,
    ]  # 9.9 m: positive; same spot, other map: not
    assert neg[0].tolist() == [
        False,
        False,
        False,
        True,
        True,
    ]  # 10.1 m: neither; 25.1 m and other map: negative
    assert not (pos & neg).any() and not pos.diagonal().any() and not neg.diagonal().any()
    assert torch.equal(pos, pos.T) and torch.equal(neg, neg.T)


def test_miner_takes_the_hardest_positive_and_negative_of_every_anchor() -> None:
    from pytorch_metric_learning.distances import LpDistance

    g = torch.Generator().manual_seed(0)
    emb = torch.randn(12, 4, generator=g)
    p = torch.cat(
        [
            torch.randint(0, 40, (12, 2), generator=g).double(),
            torch.zeros(12, 1, dtype=torch.float64),
        ],
        1,
    )
    p[0, :2] = torch.tensor([1000.0, 1000.0])  # an anchor with no positive
    pos, neg = proximity_masks(p, 10.0, 20.0)
    a, pi, ni = ProximityBatchHardMiner(distance=LpDistance(normalize_embeddings=False))(
        emb, pos, neg
    )
    d = torch.cdist(emb, emb)
    expected = [i for i in range(12) if pos[i].any() and neg[i].any()]
    assert a.tolist() == expected and 0 not in expected
    for i, j, k in zip(a.tolist(), pi.tolist(), ni.tolist()):
        assert pos[i, j] and d[i, j] == d[i][pos[i]].max()  # the farthest positive
        assert neg[i, k] and d[i, k] == d[i][neg[i]].min()  # the nearest negative


def _batch(points: torch.Tensor, xy: list[tuple[float, float]], maps: list[int]) -> Batch:
    return Batch(points, torch.zeros(len(points), dtype=torch.long), positions(xy, maps), [])


def test_contrastive_loss_is_the_batch_hard_triplet_margin_loss() -> None:
    obj = ContrastiveObjective(
        ContrastiveConfig(positive_radius=10, negative_radius=25, margin=0.5)
    )
    emb = torch.tensor([[0.0, 0], [1, 0], [0.2, 0], [0.5, 0], [0, 0.3]], requires_grad=True)
    xy, maps = [(0, 0), (5, 0), (100, 0), (104, 0), (0, 0)], [0, 0, 0, 0, 1]
    out = obj.loss(lambda x: (x, None), _batch(emb, xy, maps))
    d = torch.cdist(emb, emb).detach()
    pos, neg = proximity_masks(positions(xy, maps), 10, 25)
    terms = [
        max(0.0, float(d[i][pos[i]].max() - d[i][neg[i]].min()) + 0.5)
        for i in range(5)
        if pos[i].any()
    ]
    nonzero = [t for t in terms if t > 0]
    assert len(nonzero) == 4 and out.loss.item() == pytest.approx(sum(nonzero) / 4, rel=1e-6)
    assert out.loss.item() == pytest.approx((1.3 + 1.0 + 0.6 + 0.3) / 4, rel=1e-6)  # by hand
    out.loss.backward()
    assert emb.grad is not None and torch.isfinite(emb.grad).all() and emb.grad.abs().sum() > 0
    # only scan 3's nearest embedding (scan 2's) is one of its positives
    assert out.count == 5 and out.correct == 1


def test_classification_objective_scores_top1_and_runs_the_masked_loss_in_float32() -> None:
    from placecell.losses import MaskedCrossEntropy

    obj = ClassificationObjective(MaskedCrossEntropy(torch.tensor([[1], [0], [-1]])))
    logits = torch.tensor([[5.0, 9.0, 0.0], [0.0, 0.0, 4.0]], dtype=torch.bfloat16)
    batch = Batch(torch.zeros(2, 3), torch.tensor([0, 2]), positions([(0, 0), (0, 0)], [0, 0]), [])
    out = obj.loss(lambda x: (None, logits), batch)
    assert out.loss.dtype == torch.float32 and out.correct == 1.0 and out.count == 2
    assert out.loss.item() < 0.1  # class 1 is class 0's neighbour: its higher logit is masked


def place_world(
    n_places: int = 12, per_place: int = 3, spacing: float = 50.0
) -> tuple[np.ndarray, np.ndarray]:
    """Places ``spacing`` m apart along a line,
    ``per_place`` scans within 2 m at each, on two maps."""
    rng = np.random.default_rng(0)
    xy = np.array(
        [[spacing * (i // per_place), 0.0] for i in range(n_places * per_place)]
    ) + rng.uniform(0, 2, (n_places * per_place, 2))
    maps = (np.arange(n_places * per_place) // per_place) % 2
    return xy, maps


def test_place_batches_always_hold_positives_and_are_fixed_by_seed_and_epoch() -> None:
    xy, maps = place_world()
    b = PlaceBatches(xy, maps, batch_size=8, per_place=2, radius=10.0, seed=3)
    assert b.steps == 36 // 8
    epoch0 = b.batches(0)
    assert len(epoch0) == b.steps and epoch0 == b.batches(0) and epoch0 != b.batches(1)
    for batch in epoch0:
        assert len(batch) == 8 and len(set(batch)) == 8  # no scan twice in a batch
        for i in batch:  # every sample has a positive (same map, within 10 m) in its batch
            assert any(
                j != i and maps[j] == maps[i] and np.hypot(*(xy[i] - xy[j])) <= 10 for j in batch
            )
    b.set_epoch(0, skip=2)
    assert (
        list(b) == epoch0[2:] and len(b) == b.steps - 2
    )  # a resumed epoch continues where it stopped
    assert PlaceBatches(xy, maps, 8, 2, 10.0, seed=4).batches(0) != epoch0


def test_place_batches_give_ranks_disjoint_batches_and_refuse_what_cannot_be_filled() -> None:
    xy, maps = place_world(n_places=16)
    ranks = [PlaceBatches(xy, maps, 4, 2, 10.0, world_size=2, rank=r, seed=0) for r in range(2)]
    assert ranks[0].steps == ranks[1].steps == 48 // 8
    assert ranks[0].batches(0) != ranks[1].batches(0)
    with pytest.raises(ValueError, match="multiple"):
        PlaceBatches(xy, maps, 5, 2, 10.0)
    lonely = np.array([[0.0, 0.0], [100.0, 0.0], [200.0, 0.0], [203.0, 0.0]])
    with pytest.raises(
        ValueError, match="cannot fill a batch"
    ):  # one place only, but a batch needs two
        PlaceBatches(lonely, np.zeros(4, dtype=int), 4, 2, 10.0)
    assert PlaceBatches(lonely, np.zeros(4, dtype=int), 2, 2, 10.0).steps == 1


def test_shuffled_batches_are_the_distributed_permutation_in_full_batches() -> None:
    b = ShuffledBatches(23, 4, world_size=2, rank=1, seed=5)
    ref = DistributedSampler(
        range(23), num_replicas=2, rank=1, shuffle=True, seed=5, drop_last=True
    )
    ref.set_epoch(2)
    order = list(ref)
    b.set_epoch(2, skip=1)
    assert b.steps == 2 and list(b) == [order[4:8]]


def test_views_give_each_encoder_its_input_and_evaluation_is_deterministic() -> None:
    scan = np.random.default_rng(0).normal(0, 20, (4000, 5)).astype(np.float32)
    scan[:, 4] = np.random.default_rng(1).integers(0, 32, 4000)
    aug = AugmentConfig(decimation=4, num_points=256)
    assert isinstance(make_view(ModelConfig(), aug), PointView)
    assert make_view(ModelConfig(), aug).train(scan, np.random.default_rng(0)).shape == (256, 5)
    ri = make_view(ModelConfig(encoder="range_image", range_image={"cols": 128}), aug)
    assert isinstance(ri, RangeImageView)
    img = ri.eval(scan, "tok", 0)
    assert img.shape == (1, 32, 128) and img.dtype == np.float32
    assert np.array_equal(img, ri.eval(scan, "tok", 0)) and not np.array_equal(
        img, ri.eval(scan, "other", 0)
    )
    assert 0 < (img > 0).sum() <= 1000  # decimated to 1/4 before the projection
    a, b = ri.train(scan, np.random.default_rng(0)), ri.train(scan, np.random.default_rng(1))
    assert a.shape == img.shape and not np.array_equal(a, b)
    plain = RangeImageView(
        AugmentConfig(decimation=1, yaw=False, jitter_sigma=0, dropout=0), ri.projection
    )
    assert np.array_equal(plain.train(scan, np.random.default_rng(0)), plain.eval(scan, "tok", 0))


def test_contrastive_config_needs_whole_places_per_batch() -> None:
    with pytest.raises(ConfigError, match=r"multiple of contrastive.scans_per_place \(3\)"):
        load_config(
            None,
            ["train.objective=contrastive", "train.batch_size=8", "contrastive.scans_per_place=3"],
        )
    with pytest.raises(ConfigError, match="negative_radius"):
        load_config(None, ["contrastive.negative_radius=5"])
    with pytest.raises(ConfigError, match="does not have"):
        load_config(None, ["train.objective=contrastive", "model.head=cosface"])
    with pytest.raises(ConfigError, match="range-image encoder sees ranges only"):
        load_config(None, ["model.encoder=range_image", "model.use_intensity=true"])
    with pytest.raises(ConfigError, match="train.precision"):
        load_config(None, ["train.precision=fp16"])


def test_adam_is_fused_on_cpu_unless_switched_off() -> None:
    model = build_model(tiny_model("model.embedding_dim=8"), None, seed=0)
    assert model.head is None and model(torch.randn(2, 64, 5))[1] is None
    cfg = load_config(None, []).train
    assert build_optimizer(model.parameters(), cfg).defaults["fused"] is True
    off = load_config(None, ["train.fused=false", "train.optimizer=adamw"]).train
    assert not build_optimizer(model.parameters(), off).defaults["fused"]
