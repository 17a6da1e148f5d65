"""A range-image place encoder in the style of OverlapTransformer (Ma et al., RA-L 2022).

A scan is projected to a 32 × 1056 range image of the HDL-32E (:func:`range_image`, numpy, meant
to run in DataLoader workers). The encoder convolves over the image *height* only — stride 2 down
the rows, stride 1 and circular padding along the width — until one row of column features is
left, so a yaw rotation of the scan (a circular shift of whole columns) just shifts the features.
An optional transformer layer without positional encoding mixes the columns (still equivariant),
and an order-free pooling over columns (GeM or NetVLAD) makes the result yaw invariant; a linear
layer gives the embedding, optionally L2-normalised.

Projection conventions (OverlapTransformer's): row 0 is the highest beam (ring 31, +10.67°), row 31
the lowest (ring 0, −30.67°); the ring column gives the row when it holds a valid beam index,
otherwise the elevation is binned into the 32 equally spaced beams. Column 0 looks backwards
(azimuth ±180°), the sensor's forward axis (+x) is column 528, and columns grow clockwise (seen
from above): rotating the scene by +360°/1056 about z shifts the image by −1 column. A pixel holds
the range of its nearest point (metres); pixels without a return hold ``empty`` (−1).

>>> import numpy as np, torch
>>> img = range_image(np.array([[10.0, 0.0, 0.0, 0.0, -1.0]], dtype=np.float32))
>>> img.shape, float(img[8, 528])
((32, 1056), 10.0)
>>> enc = RangeImageEncoder(embedding_dim=64).eval()
>>> enc(torch.from_numpy(img)[None, None]).shape
torch.Size([1, 64])
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

HDL32E_ROWS = 32
HDL32E_COLS = 1056
HDL32E_FOV_UP = 10.67  # degrees, ring 31
HDL32E_FOV_DOWN = -30.67  # degrees, ring 0


def range_image(
    points: np.ndarray,
    rows: int = HDL32E_ROWS,
    cols: int = HDL32E_COLS,
    fov_up: float = HDL32E_FOV_UP,
    fov_down: float = HDL32E_FOV_DOWN,
    empty: float = -1.0,
) -> np.ndarray:
    """Spherical projection of (N, >=3) points (x, y, z[, intensity, ring]) →
    (rows, cols) float32 ranges."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(
            f"points must be an (N, >=3) array of x, y, z[, intensity, ring], got shape {pts.shape}"
        )
    xyz = pts[:, :3].astype(np.float64)
    rng = np.linalg.norm(xyz, axis=1)
    keep = np.isfinite(rng) & (rng > 0)
    xyz, rng = xyz[keep], rng[keep]
    elev = np.degrees(np.arcsin(xyz[:, 2] / np.maximum(rng, 1e-12)))
    row = np.rint((fov_up - elev) / (fov_up - fov_down) * (rows - 1))
    if pts.shape[1] >= 5:
        ring = pts[keep, 4].astype(np.float64)
        valid = (ring >= 0) & (ring <= rows - 1) & (ring == np.floor(ring))
        row = np.where(valid, rows - 1 - ring, row)
    row = np.clip(row, 0, rows - 1).astype(np.int64)
    azimuth = np.arctan2(xyz[:, 1], xyz[:, 0])
    col = np.floor(0.5 * (1.0 - azimuth / np.pi) * cols).astype(np.int64) % cols
    img = np.full(rows * cols, np.inf)
    np.minimum.at(img, row * cols + col, rng)  # the nearest return wins a shared pixel
    img[np.isinf(img)] = empty
    return img.reshape(rows, cols).astype(np.float32)


class GeM(nn.Module):
    """Generalised-mean pooling over the last axis: (B, C, W) → (B, C); p is learned (init 3)."""

    def __init__(self, p: float = 3.0, eps: float = 1e-6) -> None:
        super().__init__()
        self.p = nn.Parameter(torch.tensor(float(p)))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.clamp(min=self.eps).pow(self.p).mean(dim=-1).pow(1.0 / self.p)


class NetVLAD(nn.Module):
    """NetVLAD (Arandjelović et al., 2016) over the last axis:
    (B, C, W) → (B, K · C), normalised."""

    def __init__(self, dim: int, clusters: int = 16) -> None:
        super().__init__()
        self.assign = nn.Conv1d(dim, clusters, kernel_size=1)
        self.centroids = nn.Parameter(torch.randn(clusters, dim) * 0.1)

    @property
    def out_dim(self) -> int:
        return self.centroids.numel()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.normalize(x, dim=1)
        soft = self.assign(x).softmax(dim=1)  # (B, K, W)
        vlad = (
            torch.einsum("bkw,bcw->bkc", soft, x) - soft.sum(-1)[..., None] * self.centroids[None]
        )
        return F.normalize(F.normalize(vlad, dim=2).flatten(1), dim=1)


class _HeightBlock(nn.Module):
    """conv (3 × 3) with stride 2 down the rows and circular padding across the width, BN, ReLU."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, kernel_size=3, stride=(2, 1), padding=(1, 0), bias=False)
        self.bn = nn.BatchNorm2d(c_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.bn(self.conv(F.pad(x, (1, 1, 0, 0), mode="circular"))))


class RangeImageEncoder(nn.Module):
    """(B, 1, height, W) range images → (B, embedding_dim) yaw-invariant place embeddings.

    ``channels`` sets the stride-2 blocks (each halves the height); a final ``(h, 1)`` convolution
    collapses whatever height is left to one row of ``feature_dim`` features. ``range_scale``
    divides the input (metres) so that activations stay O(1).
    """

    def __init__(
        self,
        embedding_dim: int = 256,
        normalize: bool = True,
        height: int = HDL32E_ROWS,
        channels: Sequence[int] = (16, 32, 64, 128, 128),
        feature_dim: int = 256,
        transformer_layers: int = 1,
        heads: int = 4,
        pooling: Literal["gem", "netvlad"] = "gem",
        clusters: int = 16,
        range_scale: float = 80.0,
    ) -> None:
        super().__init__()
        if pooling not in ("gem", "netvlad"):
            raise ValueError(f"pooling must be 'gem' or 'netvlad', got {pooling!r}")
        self.height, self.normalize, self.range_scale = height, normalize, range_scale
        self.out_dim = embedding_dim  # what PlaceModel reads as its embedding size
        blocks, c_in, h = [], 1, height
        for c_out in channels:
            blocks.append(_HeightBlock(c_in, c_out))
            c_in, h = c_out, (h + 1) // 2
        self.blocks = nn.Sequential(*blocks)
        self.collapse = nn.Sequential(
            nn.Conv2d(c_in, feature_dim, kernel_size=(h, 1), bias=False),
            nn.BatchNorm2d(feature_dim),
            nn.ReLU(),
        )
        layer = nn.TransformerEncoderLayer(
            feature_dim, heads, dim_feedforward=4 * feature_dim, dropout=0.1, batch_first=True
        )
        self.mixer = (
            nn.TransformerEncoder(layer, transformer_layers, enable_nested_tensor=False)
            if transformer_layers > 0
            else None
        )
        self.pool: nn.Module = GeM() if pooling == "gem" else NetVLAD(feature_dim, clusters)
        pooled = feature_dim if pooling == "gem" else feature_dim * clusters
        self.embed = nn.Linear(pooled, embedding_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 1 or images.shape[2] != self.height:
            raise ValueError(
                f"expected range images of shape (B, 1, {self.height}, W), "
                f"got {tuple(images.shape)}"
            )
        x = self.collapse(self.blocks(images / self.range_scale)).squeeze(2)  # (B, F, W)
        if self.mixer is not None:
            x = self.mixer(x.transpose(1, 2)).transpose(1, 2)
        out = self.embed(self.pool(x))
        return F.normalize(out, dim=1) if self.normalize else out
