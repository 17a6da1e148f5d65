"""Augmentation: decimation, fixed evaluation views, geometry-preserving transforms, batching."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from placecell.augment import (
    AugmentConfig,
    collate,
    decimate,
    eval_view,
    fixed_size,
    jitter,
    random_dropout,
    random_yaw,
    sample_rng,
    train_view,
)


def scan(n: int = 34000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = np.empty((n, 5), dtype=np.float32)
    pts[:, :3] = rng.uniform(-70, 70, size=(n, 3))
    pts[:, 3] = rng.uniform(0, 255, n)
    pts[:, 4] = rng.integers(0, 32, n)
    pts[:, 0] += np.arange(n) * 1e-4  # every row distinct, so rows identify points
    return pts


def rows(a: np.ndarray) -> set[tuple]:
    return {tuple(r) for r in a.tolist()}


@pytest.mark.parametrize("k", [1, 5, 10, 20])
def test_decimation_keeps_one_in_k_distinct_points_of_the_scan(k: int) -> None:
    pts = scan()
    out = decimate(pts, k, np.random.default_rng(0))
    assert len(out) == round(len(pts) / k)
    kept = rows(out)
    assert len(kept) == len(out) and kept <= rows(pts)


def test_decimation_draws_a_different_subset_each_time() -> None:
    pts, rng = scan(2000), np.random.default_rng(0)
    assert rows(decimate(pts, 20, rng)) != rows(decimate(pts, 20, rng))


def test_eval_view_is_fixed_per_token_and_differs_between_tokens() -> None:
    pts, cfg = scan(), AugmentConfig()
    np.random.seed(1)  # the global RNG plays no part
    a = eval_view(pts, cfg, "tok-a")
    np.random.seed(2)
    eval_view(pts, cfg, "tok-b")
    assert np.array_equal(a, eval_view(pts, cfg, "tok-a"))
    assert not np.array_equal(a, eval_view(pts, cfg, "tok-b"))
    assert not np.array_equal(a, eval_view(pts, cfg, "tok-a", seed=1))
    assert rows(a) <= rows(pts)  # no jitter or rotation at evaluation


def test_train_view_shape_dtype_and_seeded_reproducibility() -> None:
    pts, cfg = scan().astype(np.float64), AugmentConfig()
    out = train_view(pts, cfg, sample_rng(0, 0, 7))
    assert out.shape == (cfg.points_per_sample, 5) == (32768 // 20, 5)
    assert out.dtype == np.float32
    assert np.array_equal(out, train_view(pts, cfg, sample_rng(0, 0, 7)))
    assert not np.array_equal(out, train_view(pts, cfg, sample_rng(0, 1, 7)))


def test_num_points_overrides_the_derived_size() -> None:
    assert AugmentConfig(decimation=5).points_per_sample == 32768 // 5
    assert AugmentConfig(num_points=1000).points_per_sample == 1000
    assert train_view(scan(500), AugmentConfig(num_points=64), np.random.default_rng(0)).shape == (
        64,
        5,
    )


def test_yaw_preserves_ranges_height_and_other_columns() -> None:
    pts = scan(1000)
    out = random_yaw(pts, np.random.default_rng(3))
    assert np.allclose(np.hypot(out[:, 0], out[:, 1]), np.hypot(pts[:, 0], pts[:, 1]), atol=1e-3)
    assert np.array_equal(out[:, 2:], pts[:, 2:])
    assert not np.allclose(out[:, :2], pts[:, :2])


def test_jitter_is_bounded_and_moves_only_xyz() -> None:
    pts = scan(1000)
    out = jitter(pts, sigma=0.02, clip=0.05, rng=np.random.default_rng(0))
    delta = np.abs(out[:, :3] - pts[:, :3])
    assert 0 < delta.max() <= 0.05 + 1e-4
    assert np.array_equal(out[:, 3:], pts[:, 3:])


def test_dropout_removes_at_most_the_fraction_and_never_everything() -> None:
    pts, rng = scan(10000), np.random.default_rng(0)
    for _ in range(20):
        assert len(pts) * 0.85 <= len(random_dropout(pts, 0.1, rng)) <= len(pts)
    assert len(random_dropout(pts[:1], 0.99, rng)) == 1


def test_fixed_size_repeats_points_only_when_short() -> None:
    rng = np.random.default_rng(0)
    short = scan(100)
    out = fixed_size(short, 250, rng)
    assert out.shape == (250, 5) and rows(out) == rows(short)
    out = fixed_size(scan(1000), 250, rng)
    assert len(rows(out)) == 250


def test_collate_stacks_into_float_and_long_tensors() -> None:
    cfg, rng = AugmentConfig(num_points=32), np.random.default_rng(0)
    batch = [(train_view(scan(300, seed=i), cfg, rng), i) for i in range(3)]
    points, labels = collate(batch)
    assert points.shape == (3, 32, 5) and points.dtype == torch.float32
    assert labels.tolist() == [0, 1, 2] and labels.dtype == torch.long


def test_bad_input_gets_clear_errors() -> None:
    with pytest.raises(ValueError, match="same shape"):
        collate([(np.zeros((4, 5), np.float32), 0), (np.zeros((5, 5), np.float32), 1)])
    with pytest.raises(ValueError, match="empty batch"):
        collate([])
    with pytest.raises(ValueError, match="no points"):
        decimate(np.zeros((0, 5), np.float32), 20, np.random.default_rng(0))
    with pytest.raises(ValueError, match="C>=3"):
        decimate(np.zeros((10, 2), np.float32), 20, np.random.default_rng(0))
    with pytest.raises(ValidationError):
        AugmentConfig(decimaton=10)  # typo
    with pytest.raises(ValidationError):
        AugmentConfig(decimation=0)
