"""Checkpoints: everything a run needs to continue bit-for-bit, and the checks that refuse a misfit.

A checkpoint (``torch.save`` of a plain dict, loadable with ``weights_only=True``) holds the
model, optimiser and scheduler states, ``epoch`` (completed epochs), ``epoch_step`` (steps done
in the epoch in progress, 0 at an epoch boundary), ``step`` (global), the RNG states of python,
numpy and torch (a list, one per torchrun rank), the resolved config, the class space (cell
table and checksum), the best validation score so far, the metric history, the load-failure
counts and ``train_seconds`` (training-loop time, for ``train.max_minutes``). With
``train.head=sampled`` ``last.pt`` also holds ``head``: the names of the per-rank shard files
beside it and the row optimiser's schedule (:mod:`placecell.training.sampled_head`). Files are
written with :func:`placecell.runs.atomic_torch_save`, so a ``kill -9`` never leaves a torn
``last.pt``.

Other steps (evaluate, index, localize) get a ready model with
:func:`placecell.models.trained.load_trained`.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from placecell.config import Config, config_from_dict
from placecell.errors import CheckpointError
from placecell.models.trained import FORMAT
from placecell.places.labels import ClassSpace
from placecell.runs import atomic_torch_save


def capture_rng() -> dict[str, Any]:
    """The global RNG states (python, numpy, torch, CUDA),
    in types ``weights_only`` loading accepts."""
    np_state = np.random.get_state(legacy=False)
    state = {
        "python": _tuples_to_lists(random.getstate()),
        "numpy": {
            **np_state,
            "state": {"key": np_state["state"]["key"].tolist(), "pos": np_state["state"]["pos"]},
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    random.setstate(_lists_to_tuples(state["python"]))
    np_state = dict(state["numpy"])
    np_state["state"] = {
        "key": np.asarray(np_state["state"]["key"], dtype=np.uint32),
        "pos": np_state["state"]["pos"],
    }
    np.random.set_state(np_state)
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (see the module docstring) atomically with the format tag."""
    atomic_torch_save({"format": FORMAT, **state}, path)


def check_compatible(path: Path, ckpt: dict[str, Any], cfg: Config, classes: ClassSpace) -> None:
    """Refuse to resume from a checkpoint of another model or another class set, saying which."""
    old_cfg = config_from_dict(ckpt["config"], f"{path} (stored config)")
    if old_cfg.train.objective != cfg.train.objective:
        raise CheckpointError(
            path,
            f"the checkpoint was trained with train.objective={old_cfg.train.objective}, "
            f"this run asks for {cfg.train.objective}",
            "resume with the run's own config (omit --config) or start a new run",
        )
    pairs = [
        (f"train.{k}", getattr(old_cfg.train, k), getattr(cfg.train, k))
        for k in ("head", "extra_classes", "head_optimizer", "trainable", "batchnorm")
    ]
    old_levels = [lv.model_dump() for lv in old_cfg.loss.levels]
    pairs.append(("loss.levels", old_levels, [lv.model_dump() for lv in cfg.loss.levels]))
    for key, old, new in pairs:  # the class heads, what trains, and their optimisers
        if old != new:
            raise CheckpointError(
                path,
                f"the checkpoint was trained with {key}={old}, this run asks for {new}",
                "resume with the run's own config (omit --config) or start a new run",
            )
    old_model = old_cfg.model.resolved().model_dump(mode="json")
    new_model = cfg.model.resolved().model_dump(mode="json")
    if old_model != new_model:
        keys = sorted(
            k for k in set(old_model) | set(new_model) if old_model.get(k) != new_model.get(k)
        )
        diff = ", ".join(
            f"model.{k}: {old_model.get(k)!r} in the checkpoint, {new_model.get(k)!r} now"
            for k in keys
        )
        raise CheckpointError(
            path,
            f"the checkpoint is of another model ({diff})",
            "resume with the run's own config (omit --config) or start a new run",
        )
    if ckpt["class_checksum"] != classes.checksum():
        raise CheckpointError(
            path,
            f"the checkpoint was trained on another class set ({ckpt['num_classes']} classes, "
            f"checksum {ckpt['class_checksum'][:12]}…; this data gives {classes.num_classes}, "
            f"{classes.checksum()[:12]}…)",
            "use the run's data settings (dataroot, protocol, split_unit, cell_size, holdout_map) "
            "or start a new run",
        )


def _tuples_to_lists(obj: Any) -> Any:
    return [_tuples_to_lists(v) for v in obj] if isinstance(obj, (tuple, list)) else obj


def _lists_to_tuples(obj: Any) -> Any:
    return tuple(_lists_to_tuples(v) for v in obj) if isinstance(obj, list) else obj
