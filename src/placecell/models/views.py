"""What an encoder eats: a scan (N, C) turned into its training view or its fixed evaluation view.

The view runs in the DataLoader workers (numpy only), for training (:mod:`placecell.training.data`)
and for embedding (:mod:`placecell.evaluation.embed`) alike, so both see the same kind of input:

* :class:`PointView` (PointNet++) — :func:`placecell.augment.train_view` / ``eval_view``:
  decimation, dropout, fixed size, yaw, jitter; seeded decimation and size for evaluation.
* :class:`RangeImageView` (range-image encoder) — the same point augmentation without the fixed
  size (an image has a fixed size anyway), then the spherical projection
  :func:`placecell.models.range_image.range_image` → (1, rows, cols) float32. The evaluation
  view is the seeded decimation of ``eval_view`` projected, so one scan always gives one image.
  A random yaw of the points is a circular column shift of the image. With the paper's
  decimation 20 a 32 × 1056 image is ~5 % filled; ``augment.decimation=1`` gives full images
  (OverlapTransformer's input).

>>> import numpy as np
>>> from placecell.augment import AugmentConfig
>>> from placecell.config import ModelConfig
>>> view = make_view(ModelConfig(encoder="range_image"), AugmentConfig(decimation=1))
>>> scan = np.random.default_rng(0).normal(0, 20, (5000, 5)).astype(np.float32)
>>> view.eval(scan, "token", 0).shape, view.train(scan, np.random.default_rng(1)).shape
((1, 32, 1056), (1, 32, 1056))
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

from placecell.augment import (
    decimate,
    eval_view,
    jitter,
    random_dropout,
    random_yaw,
    token_rng,
    train_view,
)
from placecell.config import AugmentConfig
from placecell.config.model import ModelConfig, RangeImageConfig
from placecell.models.range_image import range_image

if TYPE_CHECKING:
    import torch


class ScanView(Protocol):
    """Turns a loaded scan into one model input (picklable: it travels to DataLoader workers)."""

    def train(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...

    def eval(self, points: np.ndarray, token: str, seed: int) -> np.ndarray: ...


class PointView:
    """(N, C) points of ``augment.points_per_sample`` rows: the PointNet++ input."""

    def __init__(self, augment: AugmentConfig) -> None:
        self.augment = augment

    def train(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return train_view(points, self.augment, rng)

    def eval(self, points: np.ndarray, token: str, seed: int) -> np.ndarray:
        return eval_view(points, self.augment, token, seed)


class RangeImageView:
    """(1, rows, cols) range images of the (augmented) points: the range-image encoder's input."""

    def __init__(self, augment: AugmentConfig, projection: RangeImageConfig) -> None:
        self.augment, self.projection = augment, projection

    def _project(self, points: np.ndarray) -> np.ndarray:
        p = self.projection
        return range_image(points, p.rows, p.cols, p.fov_up, p.fov_down)[None]

    def train(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        cfg = self.augment
        pts = random_dropout(
            decimate(np.asarray(points, dtype=np.float32), cfg.decimation, rng), cfg.dropout, rng
        )
        if cfg.yaw:
            pts = random_yaw(pts, rng)
        return self._project(jitter(pts, cfg.jitter_sigma, cfg.jitter_clip, rng))

    def eval(self, points: np.ndarray, token: str, seed: int) -> np.ndarray:
        return self._project(
            decimate(
                np.asarray(points, dtype=np.float32),
                self.augment.decimation,
                token_rng(token, seed),
            )
        )


def make_view(model: ModelConfig | None, augment: AugmentConfig) -> ScanView:
    """The view for ``model.encoder``
    (points when ``model`` is None: a hand-assembled point model)."""
    if model is not None and model.encoder == "range_image":
        return RangeImageView(augment, model.range_image)
    return PointView(augment)


def model_view(model: torch.nn.Module, augment: AugmentConfig) -> ScanView:
    """The view of a built model (its :attr:`~placecell.models.place_model.PlaceModel.spec`), for
    embedding with any model object."""
    return make_view(getattr(model, "spec", None), augment)
