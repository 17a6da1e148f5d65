"""PointNet++ single-scale-grouping encoder for LiDAR scans in metres, channels-last throughout.

One set-abstraction level, for centres ``c_s`` (FPS) and neighbours ``x_j`` (ball query):

1. ``h_sj = W · [(x_j - c_s) / r ; f_j] + b`` — the first layer of the shared MLP;
2. ``h_sj ← ReLU(BN(h_sj))``, then ``ReLU(BN(W_l h_sj + b_l))`` for the remaining layers;
3. ``f_s = max_j h_sj`` — max-pool over the ball gives the centre's feature.

Two exact rewrites make it cheaper on the (S·K, C) tensors that dominate time and memory:

* the first layer is linear, so it runs as ``W_f f_j + b`` once per point (N rows, not S·K),
  gathered, plus ``W_x (x_j - c_s) / r`` from the 3-d relative coordinates of each pair;
* the last layer's BN → ReLU → max is fused (:mod:`placecell.models.pooling`); in eval mode
  the other BatchNorms are folded into their linear layers.

Shared MLPs are plain matmuls on channels-last (rows, C) tensors.

The encoder stacks the levels (the last groups all points, ``c = 0``), then FC layers and the
embedding FC:  ``e = W_e · FC(f_global) + b_e``  (L2 normalisation is the model's job).

Example::

    >>> import torch
    >>> from placecell.config.model import ModelConfig
    >>> enc = PointNet2Encoder(ModelConfig(preset="lite").resolved())
    >>> enc(torch.randn(2, 600, 5) * 10).shape
    torch.Size([2, 256])
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from placecell.config.model import ModelConfig, SetAbstractionConfig
from placecell.models.pooling import bn_relu_max, bn_sign
from placecell.models.sampling import ball_query, farthest_point_sample, index_points


class SetAbstraction(nn.Module):
    """Sample, group, shared MLP and max-pool: (B, N, 3) + (B, N, C) → (B, S, 3) + (B, S, C')."""

    def __init__(self, in_features: int, cfg: SetAbstractionConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.in_features = in_features
        widths = cfg.widths
        self.first = nn.Linear(3 + in_features, widths[0])
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.norms = nn.ModuleList(nn.BatchNorm1d(w) for w in widths)
        self.out_features = widths[-1]

    def layer_params(self) -> tuple[Tensor, list[tuple[Tensor, Tensor]]]:
        """``sign γ`` of the last BN and each linear layer's ``(W, b)`` as it runs.

        The last layer is multiplied by ``sign γ`` (the fused pooling expects it). In eval mode
        the others absorb their BatchNorm, ``W ← a W``, ``b ← a (b - μ) + β``, ``a = γ / σ``,
        so inference runs no normalisation pass over the (S·K, C) rows at all.
        """
        sign = bn_sign(self.norms[-1])
        linears = [self.first, *self.layers]
        params = []
        for i, (lin, bn) in enumerate(zip(linears, self.norms)):
            w, b = lin.weight, lin.bias
            if i == len(linears) - 1:
                w, b = w * sign[:, None], b * sign
            elif not self.training:
                a = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
                w, b = w * a[:, None], (b - bn.running_mean) * a + bn.bias
            params.append((w, b))
        return sign, params

    def forward(
        self, xyz: Tensor, feats: Tensor | None, centroids: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """``centroids`` (B, S): FPS indices computed outside (an exported graph's pre-step);
        None runs FPS here."""
        b = xyz.shape[0]
        sign, params = self.layer_params()
        weight, bias = params[0]
        r = self.cfg.radius
        if self.cfg.group_all:
            centres = xyz.new_zeros(b, 1, 3)
            rel, nidx = xyz.unsqueeze(1) / r, None  # (B, 1, N, 3): one ball holding every point
        else:
            if centroids is None:
                centroids = farthest_point_sample(xyz, self.cfg.centroids)
            centres = index_points(xyz, centroids)
            nidx = ball_query(xyz, centres, r, self.cfg.neighbours)
            rel = (index_points(xyz, nidx) - centres.unsqueeze(2)) / r  # (B, S, K, 3), metres / r
        s, k = rel.shape[1:3]
        rel = rel.reshape(b * s * k, 3)
        if feats is None:
            rows = F.linear(rel, weight, bias)
        else:  # W_f f_j + b once per point, gathered; then + W_x (x_j - c_s) / r per pair
            per_point = F.linear(feats, weight[:, 3:], bias)
            grouped = per_point.unsqueeze(1) if nidx is None else index_points(per_point, nidx)
            low = grouped.dtype  # the autocast dtype, if any
            rows = torch.addmm(
                grouped.reshape(b * s * k, -1), rel.to(low), weight[:, :3].t().to(low)
            )
        for norm, (w, bb) in zip(self.norms, params[1:]):
            rows = F.relu(norm(rows) if self.training else rows, inplace=True)
            rows = F.linear(rows, w, bb)
        pooled = bn_relu_max(rows.view(b * s, k, -1), self.norms[-1], sign)
        return centres, pooled.view(b, s, -1)


class PointNet2Encoder(nn.Module):
    """Scan (B, N, C≥3: x, y, z[, intensity, ...]) → embedding (B, D), before normalisation."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        cfg = cfg.resolved()
        self.cfg = cfg
        features = cfg.in_features
        levels = []
        for lv in cfg.levels or []:
            levels.append(SetAbstraction(features, lv))
            features = lv.widths[-1]
        self.levels = nn.ModuleList(levels)
        fc: list[nn.Module] = []
        for width in cfg.fc_widths or []:
            fc += [nn.Linear(features, width), nn.BatchNorm1d(width), nn.ReLU(inplace=True)]
            if cfg.dropout > 0:
                fc.append(nn.Dropout(cfg.dropout))
            features = width
        self.fc = nn.Sequential(*fc)
        self.embedding = nn.Linear(features, cfg.embedding_dim)
        self.out_dim: int = cfg.embedding_dim  # type: ignore[assignment]

    def split_input(self, points: Tensor) -> tuple[Tensor, Tensor | None]:
        """xyz (B, N, 3) and the optional per-point features (B, N, 1) of a batch of scans."""
        if points.dim() != 3 or points.shape[-1] < 3:
            raise ValueError(
                f"points must be (batch, num_points, channels>=3), got {tuple(points.shape)}"
            )
        if self.cfg.use_intensity and points.shape[-1] < 4:
            raise ValueError(
                f"use_intensity needs column 3 (intensity), got {points.shape[-1]} channels; "
                "pass (x, y, z, intensity, ...) or set model.use_intensity=false"
            )
        if not points.is_floating_point():
            raise ValueError(f"points must be a floating-point tensor, got {points.dtype}")
        xyz = points[..., :3].contiguous()
        feats = points[..., 3:4] * self.cfg.intensity_scale if self.cfg.use_intensity else None
        return xyz, feats

    @property
    def centroid_counts(self) -> list[int]:
        """FPS centroids of each level but the group-all one, in order."""
        return [lv.cfg.centroids for lv in self.levels if not lv.cfg.group_all]

    def forward(self, points: Tensor, centroids: list[Tensor] | None = None) -> Tensor:
        """``centroids``: each sampling level's FPS indices (B, S_l), as
        :func:`~placecell.models.sampling.farthest_point_chain` gives them; None samples here."""
        xyz, feats = self.split_input(points)
        given = list(centroids or [])
        for level in self.levels:
            idx = given.pop(0) if given and not level.cfg.group_all else None
            xyz, feats = level(xyz, feats, idx)
        assert feats is not None  # the config guarantees at least the group-all level
        return self.embedding(self.fc(feats.squeeze(1)))
