"""Training recipes of the learning study: the paper's, each sample-efficiency change alone, and
their combination, as config overrides on one base config.

* ``paper`` — the paper's recipe on the preset's encoder: every change below undone, whatever
  the preset's defaults (``PAPER``), so the study means the same when the defaults move;
* ``sweeps`` — also the 20 Hz sweeps before each training keyframe (``data.train_sweeps``);
* ``levels`` — 4 m and 16 m cells beside the 1 m ones (``loss.levels``);
* ``soft`` — soft neighbour targets, σ = 1 m (``loss.targets=soft``);
* ``head`` — the decoders on their own SGD with momentum at lr 1.0 and weight decay 5e-4, as
  arcface_torch trains its classifier (``train.head_optimizer=sgd``);
* ``head-levels`` — the two that need no sweeps and helped most alone, together: for data
  without sweeps (KITTI, Oxford, a folder of scans, a world simulated without them);
* ``best`` — all of them;
* ``noyaw`` — no random yaw rotation of the training views (``augment.yaw=false``);
* ``head-noyaw`` — ``head`` without the yaw rotation.

Contrastive training has no class head, so the head changes mean nothing to it: each recipe's
contrastive twin (:func:`contrastive_twin`) is the recipe that sees the same data and
augmentation — ``paper``, ``sweeps`` or ``noyaw`` — so that classification is always compared
with contrastive training on the same views.
"""

from __future__ import annotations

import math

from placecell.config import Config
from placecell.errors import ConfigError

PAPER = [
    "data.train_sweeps=0",
    "loss.levels=[]",
    "loss.targets=mask",
    "train.head_optimizer=same",
    "train.head_lr=null",
    "train.head_weight_decay=null",
    "augment.yaw=true",
]
SWEEPS = ["data.train_sweeps=4"]
LEVELS = ["loss.levels=[{cell_size: 4, weight: 0.5}, {cell_size: 16, weight: 0.25}]"]
SOFT = ["loss.targets=soft", "loss.sigma=1.0"]
HEAD = ["train.head_optimizer=sgd", "train.head_lr=1.0", "train.head_weight_decay=0.0005"]
NOYAW = ["augment.yaw=false"]
RECIPES: dict[str, list[str]] = {
    "paper": PAPER,
    "sweeps": PAPER + SWEEPS,
    "levels": PAPER + LEVELS,
    "soft": PAPER + SOFT,
    "head": PAPER + HEAD,
    "head-levels": PAPER + HEAD + LEVELS,
    "best": PAPER + SWEEPS + LEVELS + SOFT + HEAD,
    "noyaw": PAPER + NOYAW,
    "head-noyaw": PAPER + HEAD + NOYAW,
}
FOR_CONTRASTIVE = ("paper", "sweeps", "noyaw")
VIEW_KEYS = ("data.", "augment.")  # what contrastive training sees changes with these keys


def recipe_overrides(name: str) -> list[str]:
    """The overrides of recipe ``name`` ("" is none); a ConfigError names an unknown one."""
    if not name:
        return []
    if name not in RECIPES:
        raise ConfigError(
            "--recipes", f"unknown recipe {name!r}", f"choose from {', '.join(RECIPES)}"
        )
    return list(RECIPES[name])


def views(recipe: str) -> dict[str, str]:
    """The data and augmentation settings of a recipe (the last override of a key wins)."""
    pairs = (o.split("=", 1) for o in recipe_overrides(recipe))
    return {k.strip(): v.strip() for k, v in pairs if k.strip().startswith(VIEW_KEYS)}


def contrastive_twin(recipe: str) -> str | None:
    """The recipe contrastive training runs beside classification's ``recipe``: the one of
    :data:`FOR_CONTRASTIVE` with the same data and augmentation ("" for none; None when no
    such recipe exists)."""
    if not recipe:
        return ""
    if recipe not in RECIPES:
        return None
    return next((r for r in FOR_CONTRASTIVE if views(r) == views(recipe)), None)


def for_objective(recipe: str, objective: str) -> str | None:
    """The recipe ``objective`` runs for a listed ``recipe`` (None: none)."""
    return recipe if objective == "classification" else contrastive_twin(recipe)


def sized(cfg: Config, samples: int) -> Config:
    """``cfg`` with its epochs set so that its schedule spans about ``samples`` training samples
    (at least one epoch), counted on its own training set (keyframes and any sweeps)."""
    from placecell.training.setup import prepare_data

    n_train = len(prepare_data(cfg)[2])
    out = cfg.model_copy(deep=True)
    out.train.epochs = max(1, math.ceil(samples / max(n_train, 1)))
    return out
