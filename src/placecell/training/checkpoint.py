"""Checkpoints: everything a run needs to continue bit-for-bit, and the checks that refuse a misfit.

A checkpoint (``torch.save`` of a plain dict, loadable with ``weights_only=True``) holds the
model, optimiser and scheduler states, ``epoch`` (completed epochs), ``epoch_step`` (steps done
in the epoch in progress, 0 at an epoch boundary), ``step`` (global), the RNG states of python,
numpy and torch (a list, one per torchrun rank), the resolved config, the class space (cell
table and checksum), the best validation score so far, the metric history, the load-failure
counts and ``train_seconds`` (training-loop time, for ``train.max_minutes``). With
``train.head=sampled`` ``last.pt`` also holds ``head``: the names of the per-rank shard files
beside it and the row optimiser's schedule (:mod:`placecell.training.sampled_head`). Files are written
with :func:`placecell.runs.atomic_torch_save`, so a ``kill -9`` never leaves a torn ``last.pt``.

Other steps (evaluate, index, localize) get a ready model with :func:`load_trained`::

    trained = load_trained("runs/latest/checkpoints/best.pt")
    emb = trained.model.embed(points)          # trained.classes is the φ table of the run
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from placecell.config import Config, config_from_dict
from placecell.data.record import DataError
from placecell.labels import ClassSpace
from placecell.runs import atomic_torch_save, resolve_checkpoint

FORMAT = "placecell-checkpoint-v1"


class CheckpointError(DataError):
    """A checkpoint that is unreadable or does not fit this model / class set."""


def capture_rng() -> dict[str, Any]:
    """The global RNG states (python, numpy, torch, CUDA), in types ``weights_only`` loading accepts."""
    np_state = np.random.get_state(legacy=False)
    state = {
        "python": _tuples_to_lists(random.getstate()),
        "numpy": {**np_state, "state": {"key": np_state["state"]["key"].tolist(), "pos": np_state["state"]["pos"]}},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    random.setstate(_lists_to_tuples(state["python"]))
    np_state = dict(state["numpy"])
    np_state["state"] = {"key": np.asarray(np_state["state"]["key"], dtype=np.uint32), "pos": np_state["state"]["pos"]}
    np.random.set_state(np_state)
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def scheduler_state(scheduler: torch.optim.lr_scheduler.LRScheduler) -> dict[str, Any]:
    """The scheduler's position; its schedule function is rebuilt from the (possibly extended) config."""
    state = scheduler.state_dict()
    if "lr_lambdas" in state:
        state["lr_lambdas"] = [None] * len(state["lr_lambdas"])
    return state


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (see the module docstring) atomically with the format tag."""
    atomic_torch_save({"format": FORMAT, **state}, path)


def load_checkpoint(path: Path | str) -> tuple[Path, dict[str, Any]]:
    """The checkpoint file that ``path`` names (a run folder means its ``last.pt``) and its content."""
    path = resolve_checkpoint(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torn, truncated or foreign files all end here
        raise CheckpointError(path, f"cannot read the checkpoint ({type(exc).__name__}: {exc})",
                              "pass a .pt file written by `placecell train`") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(path, f"not a placecell checkpoint (format {ckpt.get('format') if isinstance(ckpt, dict) else type(ckpt).__name__!r})",
                              "pass a .pt file written by `placecell train`")
    return path, ckpt


def check_compatible(path: Path, ckpt: dict[str, Any], cfg: Config, classes: ClassSpace) -> None:
    """Refuse to resume from a checkpoint of another model or another class set, saying which."""
    old_cfg = config_from_dict(ckpt["config"], f"{path} (stored config)")
    if old_cfg.train.objective != cfg.train.objective:
        raise CheckpointError(path, f"the checkpoint was trained with train.objective={old_cfg.train.objective}, "
                              f"this run asks for {cfg.train.objective}",
                              "resume with the run's own config (omit --config) or start a new run")
    for key in ("head", "extra_classes"):  # the shape of the class head
        old, new = getattr(old_cfg.train, key), getattr(cfg.train, key)
        if old != new:
            raise CheckpointError(path, f"the checkpoint was trained with train.{key}={old}, this run asks for {new}",
                                  "resume with the run's own config (omit --config) or start a new run")
    old_model = old_cfg.model.resolved().model_dump(mode="json")
    new_model = cfg.model.resolved().model_dump(mode="json")
    if old_model != new_model:
        keys = sorted(k for k in set(old_model) | set(new_model) if old_model.get(k) != new_model.get(k))
        diff = ", ".join(f"model.{k}: {old_model.get(k)!r} in the checkpoint, {new_model.get(k)!r} now" for k in keys)
        raise CheckpointError(path, f"the checkpoint is of another model ({diff})",
                              "resume with the run's own config (omit --config) or start a new run")
    if ckpt["class_checksum"] != classes.checksum():
        raise CheckpointError(
            path,
            f"the checkpoint was trained on another class set ({ckpt['num_classes']} classes, checksum "
            f"{ckpt['class_checksum'][:12]}…; this data gives {classes.num_classes}, {classes.checksum()[:12]}…)",
            "use the run's data settings (dataroot, protocol, split_unit, cell_size, holdout_map) or start a new run",
        )


def load_state(module: torch.nn.Module, state: dict[str, torch.Tensor], path: Path) -> None:
    """``load_state_dict`` (strict) whose shape or key errors name the checkpoint."""
    try:
        module.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = "; ".join(line.strip() for line in first[1:4]) or first[0]
        raise CheckpointError(path, f"the weights do not fit this model: {detail}",
                              "the model settings or the class count differ; start a new run") from None


@dataclass
class Trained:
    """A trained model ready to embed, with the config and class space it was trained with."""

    model: torch.nn.Module
    config: Config
    classes: ClassSpace
    path: Path
    epoch: int


def load_trained(path: Path | str, device: str | torch.device = "cpu") -> Trained:
    """The model of a checkpoint (or of a run folder's ``last.pt``), in eval mode on ``device``."""
    from placecell.models import build_model
    from placecell.training.objectives import has_head

    path, ckpt = load_checkpoint(path)
    cfg = config_from_dict(ckpt["config"], f"{path} (stored config)")
    classes = ClassSpace.from_dict(ckpt["classes"])
    model = build_model(cfg.model, classes.num_classes if has_head(cfg) else None)
    load_state(model, ckpt["model"], path)
    model.to(device).eval()
    return Trained(model, cfg, classes, path, int(ckpt["epoch"]))


def _tuples_to_lists(obj: Any) -> Any:
    return [_tuples_to_lists(v) for v in obj] if isinstance(obj, (tuple, list)) else obj


def _lists_to_tuples(obj: Any) -> Any:
    return tuple(_lists_to_tuples(v) for v in obj) if isinstance(obj, list) else obj
