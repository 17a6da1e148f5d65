"""Multi-resolution cells (``loss.levels``): coarser decoders on the one shared embedding.

A 1 m cell holds one or two training scans, so the 1 m head's first steps say almost nothing to
the encoder. A 16 m cell holds tens of them. For every level ``l`` with cell size ``k_l·h``:

1. its class space is the fine one coarsened by ``k_l`` (:meth:`ClassSpace.coarsen`), so a
   scan's coarse class is ``parent_l[t]`` of its fine class ``t`` and follows φ;
2. its own decoder (linear or cosine, as ``model.head``) gives logits ``z_l = W_l e``;
3. its loss is the run's loss (mask or soft targets) with its own neighbour radius;
4. ``L = L_fine + Σ_l w_l · L_l``.

Retrieval uses the embedding only, so the levels change training and nothing else.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from placecell.config import Config
from placecell.losses import build_loss, soft_radius
from placecell.models import LinearHead, NormalizedHead
from placecell.places.labels import ClassSpace


def class_loss(cfg: Config, classes: ClassSpace, radius: int) -> nn.Module:
    """The run's loss over ``classes``: its mask of ``radius`` cells, or soft targets."""
    loss = cfg.loss
    if loss.targets == "soft":
        radius = soft_radius(loss.sigma, classes.cell_size, radius)
    centres = classes.centre(range(classes.num_classes)) if loss.targets == "soft" else None
    return build_loss(loss, cfg.model.head, classes.neighbour_table(radius), centres)


class Level(nn.Module):
    """One coarser level: its decoder, the fine → coarse class table and its loss."""

    def __init__(self, decoder: nn.Module, parents: Tensor, criterion: nn.Module, weight: float):
        super().__init__()
        self.decoder = decoder
        self.register_buffer("parents", parents.long(), persistent=False)
        self.criterion = criterion
        self.weight = float(weight)

    def forward(self, emb: Tensor, labels: Tensor) -> Tensor:
        return self.weight * self.criterion(self.decoder(emb).float(), self.parents[labels])


class CoarseLevels(nn.Module):
    """The sum of every level's weighted loss, added to the fine loss by the objective."""

    def __init__(self, levels: list[Level]) -> None:
        super().__init__()
        self.levels = nn.ModuleList(levels)

    def forward(self, emb: Tensor, labels: Tensor) -> Tensor:
        return sum((level(emb, labels) for level in self.levels), emb.new_zeros(()))

    def sizes(self) -> list[int]:
        return [int(level.decoder.weight.shape[0]) for level in self.levels]


def build_levels(cfg: Config, classes: ClassSpace, dim: int) -> CoarseLevels | None:
    """The levels ``cfg.loss.levels`` names (None when there are none), reproducible from
    ``train.seed`` without touching the global RNG."""
    if not cfg.loss.levels:
        return None
    head_type = LinearHead if cfg.model.head == "linear" else NormalizedHead
    levels = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.train.seed + 7919)
        for spec in cfg.loss.levels:
            factor = round(spec.cell_size / classes.cell_size)
            coarse, parents = classes.coarsen(factor)
            levels.append(
                Level(
                    head_type(dim, coarse.num_classes),
                    torch.from_numpy(parents),
                    class_loss(cfg, coarse, spec.neighbour_radius),
                    spec.weight,
                )
            )
    return CoarseLevels(levels)
