"""Masked cross-entropy: neighbouring cells are neither target nor negative (the paper's loss).

For a sample of class ``t`` with logits ``z`` (B, C) and the neighbour table ``Nb`` (C, M) from
:meth:`placecell.places.labels.ClassSpace.neighbour_table` (classes within r cells on the same map,
padded with -1):

1. margin (only on cosine logits from :class:`~placecell.models.decoders.NormalizedHead`):
   CosFace ``z_t ← cos θ_t - m``; ArcFace ``z_t ← cos(θ_t + m)`` (``cos θ_t - m·sin m`` once
   ``θ_t + m > π``, where the cosine would turn back up); then every logit ``z ← s·z``;
2. mask: ``z_c ← -∞`` for every ``c ∈ Nb[t]``, ``c ≠ t`` (the target always keeps its logit);
3. ``L = -log softmax(z)_t``, averaged over the batch.

A masked logit gets softmax weight exactly 0, so its gradient is exactly 0 and the loss stays
finite (the target is never masked). With ``r = 0`` (M = 0 or all -1) and no margin this is
``F.cross_entropy``.

Example::

    >>> import torch
    >>> nb = torch.tensor([[1], [0], [-1]])          # classes 0 and 1 are neighbours
    >>> loss = MaskedCrossEntropy(nb)
    >>> z = torch.tensor([[2.0, 5.0, 0.0]])
    >>> float(loss(z, torch.tensor([0]))) < 0.2      # class 1's high logit is ignored
    True
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from placecell.config import LossConfig

Margin = Literal["none", "cosface", "arcface"]
DEFAULT_MARGIN = {"cosface": 0.4, "arcface": 0.5}  # insightface's settings
_ACOS_EPS = 1e-7  # keeps d acos / dx finite at |cos| = 1


def mask_neighbours(logits: Tensor, targets: Tensor, neighbours: Tensor) -> Tensor:
    """``logits`` with every neighbour of each sample's target set to -∞ (the target itself
    kept)."""
    if neighbours.shape[1] == 0:
        return logits
    rows = neighbours[targets]  # (B, M)
    hit = (rows >= 0) & (rows != targets[:, None])
    # Padding and self entries write False onto the target's own column, which is never masked.
    cols = torch.where(hit, rows, targets[:, None])
    mask = torch.zeros_like(logits, dtype=torch.bool).scatter_(1, cols, hit)
    return logits.masked_fill(mask, float("-inf"))


def apply_margin(cosine: Tensor, targets: Tensor, margin: Margin, m: float, scale: float) -> Tensor:
    """Scaled logits ``s·z`` with the CosFace / ArcFace margin on each target's cosine."""
    if margin == "none":
        return cosine
    t = targets[:, None]
    cos_t = cosine.gather(1, t)
    if margin == "cosface":
        new_t = cos_t - m
    else:
        theta = torch.acos(cos_t.clamp(-1.0 + _ACOS_EPS, 1.0 - _ACOS_EPS))
        new_t = torch.where(theta + m <= math.pi, torch.cos(theta + m), cos_t - m * math.sin(m))
    return cosine.scatter(1, t, new_t) * scale


class MaskedCrossEntropy(nn.Module):
    """Cross-entropy over (B, C) logits in which each target's neighbour cells are ignored."""

    def __init__(
        self,
        neighbours: Tensor | np.ndarray,
        margin: Margin = "none",
        scale: float = 64.0,
        m: float | None = None,
    ) -> None:
        super().__init__()
        table = torch.as_tensor(neighbours)
        if table.dim() != 2 or table.dtype not in (torch.int64, torch.int32):
            raise ValueError(
                f"neighbours must be an integer table (num_classes, M) padded with -1, "
                f"got {tuple(table.shape)} {table.dtype}; "
                "build it with ClassSpace.neighbour_table(r)"
            )
        table = table.long()
        if table.numel() and (table.min() < -1 or table.max() >= table.shape[0]):
            raise ValueError(f"neighbour ids must lie in -1..{table.shape[0] - 1}")
        if margin not in ("none", "cosface", "arcface"):
            raise ValueError(f"margin must be 'none', 'cosface' or 'arcface', got {margin!r}")
        self.register_buffer("neighbours", table, persistent=False)
        self.margin: Margin = margin
        self.scale = float(scale)
        self.m = float(m if m is not None else DEFAULT_MARGIN.get(margin, 0.0))

    @property
    def num_classes(self) -> int:
        return int(self.neighbours.shape[0])

    def logits(self, logits: Tensor, targets: Tensor) -> Tensor:
        """The logits the softmax sees: margin and scale applied, neighbours at -∞."""
        if logits.dim() != 2 or logits.shape[1] != self.num_classes:
            raise ValueError(
                f"logits must be (batch, {self.num_classes}) for this neighbour table, "
                f"got {tuple(logits.shape)}"
            )
        if targets.shape != logits.shape[:1]:
            raise ValueError(f"targets must be ({logits.shape[0]},), got {tuple(targets.shape)}")
        z = apply_margin(logits, targets, self.margin, self.m, self.scale)
        return mask_neighbours(z, targets, self.neighbours)

    def forward(self, logits: Tensor, targets: Tensor) -> Tensor:
        return F.cross_entropy(self.logits(logits, targets), targets)

    def extra_repr(self) -> str:
        m = self.neighbours.shape[1]
        return (
            f"classes={self.num_classes}, M={m}, margin={self.margin}, m={self.m}, s={self.scale}"
        )


class SoftNeighbourCrossEntropy(MaskedCrossEntropy):
    """Cross-entropy against a target spread over nearby cells instead of masking them.

    With ``d_tc`` the distance in metres between the centres of cells ``t`` and ``c``:

    1. ``q_c ∝ exp(-d_tc² / 2σ²)`` over ``t`` and the cells of ``Nb[t]``, summing to 1;
    2. ``L = -Σ_c q_c log softmax(z)_c`` (margin and scale as in the masked loss).

    A nearby cell is then a partial target, not a free pass: the embedding is pulled towards
    every cell the scan nearly lies in. As σ → 0 this is the plain cross-entropy.
    """

    def __init__(self, neighbours: Tensor | np.ndarray, weights: Tensor | np.ndarray, **kw) -> None:
        super().__init__(neighbours, **kw)
        w = torch.as_tensor(weights, dtype=torch.float32)
        if w.shape != self.neighbours.shape:
            raise ValueError(f"weights {tuple(w.shape)} must match neighbours")
        self.register_buffer("weights", w.masked_fill(self.neighbours < 0, 0.0), persistent=False)

    def targets(self, targets: Tensor) -> tuple[Tensor, Tensor]:
        """Columns (B, 1+M) and their target mass (B, 1+M): the target first, padding at 0."""
        cols = torch.cat([targets[:, None], self.neighbours[targets].clamp_min(0)], 1)
        mass = torch.cat(
            [torch.ones_like(targets[:, None], dtype=torch.float32), self.weights[targets]], 1
        )
        return cols, mass / mass.sum(1, keepdim=True)

    def forward(self, logits: Tensor, targets: Tensor) -> Tensor:
        z = apply_margin(logits, targets, self.margin, self.m, self.scale)
        cols, mass = self.targets(targets)
        return -(mass * F.log_softmax(z, 1).gather(1, cols)).sum(1).mean()


def gaussian_weights(neighbours: np.ndarray, centres: np.ndarray, sigma: float) -> np.ndarray:
    """``exp(-d² / 2σ²)`` for every entry of the neighbour table (0 for padding); ``centres``
    (C, 2) are the cell centres in metres."""
    nb = np.asarray(neighbours)
    d2 = ((centres[np.maximum(nb, 0)] - centres[:, None, :]) ** 2).sum(-1)
    return np.where(nb >= 0, np.exp(-d2 / (2.0 * sigma * sigma)), 0.0).astype(np.float32)


def soft_radius(sigma: float, cell_size: float, mask_radius: int) -> int:
    """Cells that soft targets reach: 3σ, and at least the mask's radius."""
    return max(int(mask_radius), int(math.ceil(3.0 * sigma / cell_size)))


def build_loss(
    cfg: LossConfig,
    head: str,
    neighbours: Tensor | np.ndarray,
    centres: np.ndarray | None = None,
) -> MaskedCrossEntropy:
    """The loss that fits ``model.head``: linear → plain masked CE; cosface/arcface → that margin.

    ``neighbours`` is ``ClassSpace.neighbour_table(r)``: ``r = cfg.neighbour_radius`` for the
    mask, :func:`soft_radius` for ``cfg.targets == "soft"``, which also needs the cell
    ``centres`` (C, 2) in metres.
    """
    margin: Margin = "none" if head == "linear" else head  # type: ignore[assignment]
    kw = {"margin": margin, "scale": cfg.scale, "m": cfg.margin}
    if cfg.targets == "soft":
        if centres is None:
            raise ValueError("loss.targets=soft needs the cell centres")
        weights = gaussian_weights(np.asarray(neighbours), centres, cfg.sigma)
        return SoftNeighbourCrossEntropy(neighbours, weights, **kw)
    return MaskedCrossEntropy(neighbours, **kw)
