"""Optimiser and learning-rate schedule from :class:`placecell.config.TrainConfig`.

The schedule is a pure function of the global step (linear warm-up, then cosine / step / constant),
stepped once per optimiser step. It therefore resumes exactly from ``scheduler.state_dict()``,
and its horizon (``epochs × steps_per_epoch``) does not depend on ``max_steps``.
:class:`Optimisers` holds the run's optimisers and their schedules, stepped, saved and restored
as one.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from placecell.config import TrainConfig
from placecell.errors import ConfigError
from placecell.models.partial_fc import RowAdam, RowSGD
from placecell.models.partial_fc.sparse_optim import RowStore


def build_optimizer(params, cfg: TrainConfig) -> torch.optim.Optimizer:
    """Adam, AdamW or SGD (with momentum) at ``cfg.lr`` and ``cfg.weight_decay``.

    Adam / AdamW take torch's fused kernel (one kernel for every parameter's update, CPU and
    CUDA) when ``cfg.fused`` and every parameter is a floating-point tensor on a device that has
    it; otherwise the default (for-each) implementation. Both are deterministic on CPU.
    """
    params = list(params)
    if cfg.optimizer in ("adam", "adamw"):
        kind = torch.optim.Adam if cfg.optimizer == "adam" else torch.optim.AdamW
        return kind(
            params,
            lr=cfg.lr,
            weight_decay=cfg.weight_decay,
            fused=fused_supported(params) and cfg.fused,
        )
    return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def head_lr_wd(cfg: TrainConfig) -> tuple[float, float]:
    """The class decoders' learning rate and weight decay: ``train.head_lr`` /
    ``head_weight_decay`` where set, else the run's."""
    lr = cfg.lr if cfg.head_lr is None else cfg.head_lr
    wd = cfg.weight_decay if cfg.head_weight_decay is None else cfg.head_weight_decay
    return lr, wd


def build_optimizers(
    model: torch.nn.Module, extra: torch.nn.Module | None, cfg: TrainConfig
) -> tuple[torch.optim.Optimizer, torch.optim.Optimizer | None]:
    """The run's optimiser, and a second one for the class decoders when they train apart.

    The decoders are ``model.head`` and ``extra`` (the coarser levels' decoders). With
    ``train.head_lr`` / ``head_weight_decay`` they get their own parameter group; with
    ``train.head_optimizer=sgd`` their own SGD with momentum (returned second, stepped on the
    same schedule). With neither, one group over everything, exactly the paper recipe's.
    """
    head = [p for m in (model.head, extra) if m is not None for p in m.parameters()]
    mine = {id(p) for p in head}
    body = [p for p in model.parameters() if id(p) not in mine and p.requires_grad]
    lr, wd = head_lr_wd(cfg)
    if cfg.head_optimizer == "sgd" and head:
        sgd = torch.optim.SGD(head, lr=lr, momentum=cfg.momentum, weight_decay=wd)
        return build_optimizer(body, cfg), sgd
    if cfg.head_lr is None and cfg.head_weight_decay is None:
        return build_optimizer(body + head, cfg), None
    groups = [{"params": body}] + ([{"params": head, "lr": lr, "weight_decay": wd}] if head else [])
    return build_optimizer(groups, cfg), None


class Optimisers:
    """The run's optimiser and, when the decoders train apart, theirs, each on its own schedule.

    The loop steps, saves and restores them together; the checkpoint keys (``optimizer``,
    ``scheduler``, ``head_optimizer``, ``head_scheduler``) are the ones :mod:`checkpoint`
    documents.
    """

    def __init__(
        self,
        model: torch.nn.Module,
        extra: torch.nn.Module | None,
        cfg: TrainConfig,
        steps_per_epoch: int,
    ) -> None:
        self.main, self.head = build_optimizers(model, extra, cfg)
        self.main_sched = build_scheduler(self.main, cfg, steps_per_epoch)
        self.head_sched = build_scheduler(self.head, cfg, steps_per_epoch) if self.head else None

    @property
    def lr(self) -> float:
        """The learning rate of the run's first parameter group (the encoder's), as logged."""
        return self.main.param_groups[0]["lr"]

    def zero_grad(self) -> None:
        for opt in (self.main, self.head):
            if opt is not None:
                opt.zero_grad(set_to_none=True)

    def step(self) -> None:
        """One optimiser step, then one schedule step, for each."""
        for opt, sched in ((self.main, self.main_sched), (self.head, self.head_sched)):
            if opt is not None:
                opt.step()
                sched.step()

    def state_dict(self) -> dict[str, Any]:
        state = {"optimizer": self.main.state_dict(), "scheduler": scheduler_state(self.main_sched)}
        if self.head is not None:
            state["head_optimizer"] = self.head.state_dict()
            state["head_scheduler"] = scheduler_state(self.head_sched)
        return state

    def load_state_dict(self, ckpt: dict[str, Any]) -> None:
        """Restore from a checkpoint dict (the keys of :meth:`state_dict`)."""
        self.main.load_state_dict(ckpt["optimizer"])
        self.main_sched.load_state_dict(ckpt["scheduler"])
        if self.head is not None:
            self.head.load_state_dict(ckpt["head_optimizer"])
            self.head_sched.load_state_dict(ckpt["head_scheduler"])


def build_row_optimizer(head: RowStore, cfg: TrainConfig) -> torch.optim.Optimizer:
    """The lazy twin of :func:`build_optimizers`' decoder optimiser for a sampled head's rows
    (``train.head=sampled``), so that both heads train their classes alike.

    ``train.head_optimizer=sgd`` (or ``train.optimizer=sgd``) → :class:`RowSGD` with
    ``train.momentum``; otherwise adam → :class:`RowAdam`, adamw → its decoupled form. The rows
    take ``train.head_lr`` / ``head_weight_decay`` where they are set, else ``lr`` /
    ``weight_decay``.
    """
    lr, wd = head_lr_wd(cfg)
    if cfg.head_optimizer == "sgd" or cfg.optimizer == "sgd":
        return RowSGD(head, lr=lr, momentum=cfg.momentum, weight_decay=wd)
    return RowAdam(head, lr=lr, weight_decay=wd, decoupled=cfg.optimizer == "adamw")


def fused_supported(params: list) -> bool:
    """Whether the fused Adam kernel takes these parameters (floating point, on CPU or CUDA)."""
    tensors = [p["params"] if isinstance(p, dict) else [p] for p in params]
    flat = [t for group in tensors for t in group]
    return bool(flat) and all(
        t.is_floating_point() and t.device.type in ("cpu", "cuda") for t in flat
    )


class LRFactor:
    """The multiplier of the base learning rate at a global step
    (a callable object, so it pickles)."""

    def __init__(self, cfg: TrainConfig, steps_per_epoch: int) -> None:
        self.kind = cfg.scheduler
        self.warmup = cfg.warmup
        self.total = max(cfg.epochs * steps_per_epoch, 1)
        self.steps_per_epoch = max(steps_per_epoch, 1)
        self.step_epochs = cfg.step_epochs
        self.gamma = cfg.gamma

    def __call__(self, step: int) -> float:
        if step < self.warmup:
            return (step + 1) / self.warmup
        if self.kind == "cosine":
            span = max(self.total - self.warmup, 1)
            progress = min((step - self.warmup) / span, 1.0)
            return 0.5 * (1.0 + math.cos(math.pi * progress))
        if self.kind == "step":
            return self.gamma ** ((step // self.steps_per_epoch) // self.step_epochs)
        return 1.0


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: TrainConfig, steps_per_epoch: int
) -> torch.optim.lr_scheduler.LambdaLR:
    """A per-step :class:`~torch.optim.lr_scheduler.LambdaLR` over :class:`LRFactor`."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, LRFactor(cfg, steps_per_epoch))


def scheduler_state(scheduler: torch.optim.lr_scheduler.LRScheduler) -> dict[str, Any]:
    """The scheduler's position; its schedule function is rebuilt from the
    (possibly extended) config."""
    state = scheduler.state_dict()
    if "lr_lambdas" in state:
        state["lr_lambdas"] = [None] * len(state["lr_lambdas"])
    return state


def freeze_batchnorm(model: torch.nn.Module) -> None:
    """Put every BatchNorm of ``model`` in eval mode (call after ``model.train()``): it
    normalises with its running statistics and stops updating them, while γ and β still train.
    The embedding's neck (``model.neck``) keeps tracking the batches: standardising the
    embedding is its whole job."""
    for name, m in model.named_modules():
        if (
            isinstance(m, torch.nn.modules.batchnorm._BatchNorm)
            and name.rsplit(".", 1)[-1] != "neck"
        ):
            m.eval()


def freeze_encoder(encoder: torch.nn.Module) -> None:
    """Keep every weight of ``encoder`` but its last linear layer (``encoder.embedding``) at its
    initial value (``train.trainable=embedding``), so that training learns a projection of the
    initial random features instead of replacing them: a random PointNet++ retrieves well on its
    own, and its BatchNorms at their initial statistics are what keeps it so (the caller puts
    them in eval mode with :func:`freeze_batchnorm`)."""
    last = getattr(encoder, "embedding", None)
    if not isinstance(last, torch.nn.Linear):
        raise ConfigError(
            "train.trainable",
            f"embedding needs an encoder whose last layer is a linear `embedding`; "
            f"{type(encoder).__name__} has none",
            "use train.trainable=all with this encoder",
        )
    keep = {id(p) for p in last.parameters()}
    for p in encoder.parameters():
        p.requires_grad_(id(p) in keep)
