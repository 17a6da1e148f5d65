"""Training recipes of the learning study: the paper's, each sample-efficiency change alone, and
any combination of them, as config overrides on one base config.

A recipe is ``paper`` or changes joined by ``+`` (``head+levels+noyaw``), each undone by
``paper`` and applied on top of it in the order written:

* ``paper`` — the paper's recipe on the preset's encoder: every change below undone, whatever
  the preset's defaults (``PAPER``), so the study means the same when the defaults move;
* ``sweeps`` — also the 20 Hz sweeps before each training keyframe (``data.train_sweeps``);
* ``levels`` — 4 m and 16 m cells beside the 1 m ones (``loss.levels``);
* ``coarse`` — the same levels at weight 1 each, as much as the 1 m cells (after ``levels``
  it replaces them);
* ``mask4`` — the 1 m cells' mask widened to 4 cells (``loss.neighbour_radius=4``), so that
  scans 2–4 m apart are no longer pushed apart;
* ``soft`` — soft neighbour targets, σ = 1 m (``loss.targets=soft``);
* ``head`` — the decoders on their own SGD with momentum at lr 1.0 and weight decay 5e-4, as
  arcface_torch trains its classifier (``train.head_optimizer=sgd``);
* ``head3`` — ``head`` at lr 3, the rate the presets give the decoders with the neck;
* ``noyaw`` — no random yaw rotation of the training views (``augment.yaw=false``);
* ``neck`` — every embedding channel standardised before the L2 normalisation and the decoder
  (``model.neck=batchnorm``).

Some combinations have names of their own (``NAMED``), which earlier studies' run folders carry:
``head-levels`` (the two that need no sweeps, for KITTI, Oxford or a folder of scans), ``best``
(sweeps, levels, soft and head), ``head-noyaw``, ``defaults`` (``head3``, ``coarse``,
``noyaw`` and ``neck``: what the ``lite`` and ``paper`` presets train with; a test checks
it), and ``light`` (``defaults`` with ``levels`` instead of ``coarse``: what the ``demo``
preset trains with at its short budget, and what earlier studies ran as ``defaults``).

Contrastive training has no class head, so the head changes mean nothing to it: each recipe's
contrastive twin (:func:`contrastive_twin`) keeps only the changes to the data and augmentation
— ``paper``, ``sweeps``, ``noyaw`` or ``sweeps+noyaw`` — so that classification is always
compared with contrastive training on the same views.
"""

from __future__ import annotations

import math

from placecell.config import Config
from placecell.errors import ConfigError

PAPER = [
    "data.train_sweeps=0",
    "loss.levels=[]",
    "loss.targets=mask",
    "loss.neighbour_radius=1",
    "train.head_optimizer=same",
    "train.head_lr=null",
    "train.head_weight_decay=null",
    "augment.yaw=true",
    "model.neck=none",
]


def _head_sgd(lr: float) -> list[str]:
    """The decoders on their own SGD at ``lr``, weight decay 5e-4 (``head``, ``head3``)."""
    return ["train.head_optimizer=sgd", f"train.head_lr={lr}", "train.head_weight_decay=0.0005"]


def _levels(w4: float, w16: float) -> list[str]:
    """The 4 m and 16 m cells at weights ``w4`` and ``w16`` (``levels``, ``coarse``)."""
    return [f"loss.levels=[{{cell_size: 4, weight: {w4}}}, {{cell_size: 16, weight: {w16}}}]"]


CHANGES: dict[str, list[str]] = {
    "sweeps": ["data.train_sweeps=4"],
    "levels": _levels(0.5, 0.25),
    "coarse": _levels(1.0, 1.0),
    "mask4": ["loss.neighbour_radius=4"],
    "soft": ["loss.targets=soft", "loss.sigma=1.0"],
    "head": _head_sgd(1.0),
    "head3": _head_sgd(3.0),
    "noyaw": ["augment.yaw=false"],
    "neck": ["model.neck=batchnorm"],
}
NAMED: dict[str, tuple[str, ...]] = {
    "paper": (),
    "head-levels": ("head", "levels"),
    "best": ("sweeps", "levels", "soft", "head"),
    "head-noyaw": ("head", "noyaw"),
    "defaults": ("head3", "coarse", "noyaw", "neck"),
    "light": ("head3", "levels", "noyaw", "neck"),
}
RECIPES = ["paper", *CHANGES, *[n for n in NAMED if n != "paper"]]  # the names --recipes lists
VIEW_KEYS = ("data.", "augment.")  # what contrastive training sees changes with these keys
VIEWS = [c for c, o in CHANGES.items() if all(x.startswith(VIEW_KEYS) for x in o)]


def changes(recipe: str) -> list[str]:
    """The changes of ``recipe`` in the order written, each once; a ConfigError names an
    unknown part."""
    out: list[str] = []
    for part in (p.strip() for p in recipe.split("+")):
        if part not in CHANGES and part not in NAMED:
            raise ConfigError(
                "--recipes",
                f"unknown recipe {part!r} in {recipe!r}",
                f"choose from {', '.join(RECIPES)}, or join changes with '+'",
            )
        out += NAMED.get(part, (part,))
    return list(dict.fromkeys(out))


def recipe_overrides(name: str) -> list[str]:
    """The overrides of recipe ``name`` ("" is none): the paper's, then each change's."""
    if not name:
        return []
    return PAPER + [o for c in changes(name) for o in CHANGES[c]]


def parse_recipes(text: str) -> list[str]:
    """``"paper,head+noyaw"`` → the list, each recipe checked (a ConfigError names it)."""
    names = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    if not names:
        raise ConfigError("--recipes", "empty list", f"choose from {', '.join(RECIPES)}")
    for name in names:
        changes(name)
    return names


def contrastive_twin(recipe: str) -> str | None:
    """The recipe contrastive training runs beside classification's ``recipe``: its changes to
    the data and augmentation alone, ``paper`` if none ("" for ""; None for an unknown recipe)."""
    if not recipe:
        return ""
    try:
        mine = changes(recipe)
    except ConfigError:
        return None
    return "+".join(c for c in VIEWS if c in mine) or "paper"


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
