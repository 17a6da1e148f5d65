"""Point-cloud augmentation on numpy arrays, cheap enough for DataLoader workers.

A scan is an (N, C≥3) float32 array (x, y, z, intensity, ring, ...); only xyz is moved.
Training view of a scan, with a fresh ``np.random.Generator`` per draw:

1. decimation — keep a random ``round(N / k)`` of the points, k ∈ {1, 5, 10, 20} (paper: 20);
2. dropout — drop a further random fraction ``u ~ U(0, dropout)`` of them;
3. fixed size — exactly ``num_points`` rows (a random subset, or every point plus random repeats
   when short), in random order so that ball query's "first K in index order" is a random K;
4. yaw — rotate about z by ``α ~ U(0, 2π)``;
5. jitter — ``xyz += clip(N(0, σ²), ±clip)``.

Evaluation view: steps 1 and 3 only, with a generator seeded from a stable hash of the scan
token, so a scan embeds to the same vector in every run, process and worker.

Example::

    >>> import numpy as np
    >>> cfg = AugmentConfig(decimation=20)
    >>> scan = np.random.default_rng(0).normal(size=(34000, 5)).astype(np.float32)
    >>> train_view(scan, cfg, np.random.default_rng(1)).shape, cfg.points_per_sample
    ((1638, 5), 1638)
    >>> bool((eval_view(scan, cfg, "tok") == eval_view(scan, cfg, "tok")).all())
    True
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import numpy as np
import torch

from placecell.config import AugmentConfig


def _check(points: np.ndarray) -> None:
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, C>=3), got shape {points.shape}")
    if len(points) == 0:
        raise ValueError("scan has no points; the loader should have reported it as an empty scan")


def decimate(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """A random ``round(N / k)`` of the rows (at least one), in random order."""
    _check(points)
    if k == 1:
        return points
    keep = max(1, round(len(points) / k))
    return points[rng.choice(len(points), size=keep, replace=False)]


def random_dropout(points: np.ndarray, max_fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Drop a random fraction ``u ~ U(0, max_fraction)`` of the rows, keeping at least one."""
    _check(points)
    if max_fraction <= 0:
        return points
    keep = rng.random(len(points)) >= rng.uniform(0.0, max_fraction)
    return points[keep] if keep.any() else points[:1]


def fixed_size(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Exactly ``n`` rows in random order: a subset, or all rows plus random repeats when short."""
    _check(points)
    if len(points) >= n:
        return points[rng.choice(len(points), size=n, replace=False)]
    extra = rng.integers(0, len(points), size=n - len(points))
    return points[rng.permutation(np.concatenate([np.arange(len(points)), extra]))]


def random_yaw(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Rotate xyz about z by a uniform random angle (a copy; other columns untouched)."""
    _check(points)
    a = rng.uniform(0.0, 2.0 * np.pi)
    c, s = np.cos(a), np.sin(a)
    out = points.copy()
    x, y = points[:, 0], points[:, 1]
    out[:, 0] = c * x - s * y
    out[:, 1] = s * x + c * y
    return out


def jitter(points: np.ndarray, sigma: float, clip: float, rng: np.random.Generator) -> np.ndarray:
    """xyz plus clipped Gaussian noise (a copy; other columns untouched)."""
    _check(points)
    if sigma <= 0:
        return points
    out = points.copy()
    noise = rng.normal(0.0, sigma, size=(len(points), 3))
    out[:, :3] += np.clip(noise, -clip, clip).astype(points.dtype)
    return out


def train_view(points: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    """One random training view (``cfg.points_per_sample`` rows, float32) of a scan."""
    pts = decimate(np.asarray(points, dtype=np.float32), cfg.decimation, rng)
    pts = random_dropout(pts, cfg.dropout, rng)
    pts = fixed_size(pts, cfg.points_per_sample, rng)
    if cfg.yaw:
        pts = random_yaw(pts, rng)
    return jitter(pts, cfg.jitter_sigma, cfg.jitter_clip, rng)


def token_rng(token: str, seed: int = 0) -> np.random.Generator:
    """A generator fixed by the scan token and a seed (blake2b, stable across processes)."""
    digest = hashlib.blake2b(token.encode("utf-8"), digest_size=8).digest()
    return np.random.default_rng([seed, int.from_bytes(digest, "little")])


def sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The generator for drawing sample ``index`` in ``epoch``: same seed, same views, any
    workers."""
    return np.random.default_rng([seed, epoch, index])


def eval_view(points: np.ndarray, cfg: AugmentConfig, token: str, seed: int = 0) -> np.ndarray:
    """The fixed evaluation view of a scan: seeded decimation and sizing, no yaw, jitter or
    dropout."""
    rng = token_rng(token, seed)
    pts = decimate(np.asarray(points, dtype=np.float32), cfg.decimation, rng)
    return fixed_size(pts, cfg.points_per_sample, rng)


def collate(batch: Sequence[tuple[np.ndarray, int]]) -> tuple[torch.Tensor, torch.Tensor]:
    """``[(points (N, C), label), ...]`` → ``(float32 (B, N, C), int64 (B,))`` for the model."""
    if not batch:
        raise ValueError("cannot collate an empty batch")
    shapes = {p.shape for p, _ in batch}
    if len(shapes) != 1:
        raise ValueError(
            f"all samples in a batch need the same shape, got {sorted(shapes)}; "
            "pass them through train_view / eval_view (fixed_size) first"
        )
    points = torch.from_numpy(np.stack([np.asarray(p, dtype=np.float32) for p, _ in batch]))
    labels = torch.as_tensor([int(label) for _, label in batch], dtype=torch.long)
    return points, labels
