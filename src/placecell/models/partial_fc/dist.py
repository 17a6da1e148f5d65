"""Batch-sized collectives of Partial FC: gather the batch, and a softmax cross-entropy over shards.

Every message is of batch size (N·D for embeddings, N for labels and per-sample scalars); none
depends on the number of classes. With no initialised process group, or a group of one, every
collective is skipped, so one process needs no ``torch.distributed`` setup at all.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.distributed as tdist
from torch import Tensor


class Comm:
    """A process group (``None``: the global one when initialised) or a single process."""

    def __init__(self, group: Any = None) -> None:
        active = tdist.is_available() and tdist.is_initialized()
        self.group = group
        self.rank = tdist.get_rank(group) if active else 0
        self.size = tdist.get_world_size(group) if active else 1
        self.enabled = active and self.size > 1

    def all_reduce(self, t: Tensor, op: str = "sum") -> Tensor:
        if self.enabled:
            tdist.all_reduce(
                t, op=tdist.ReduceOp.MAX if op == "max" else tdist.ReduceOp.SUM, group=self.group
            )
        return t

    def sizes(self, batch: int, device: torch.device) -> list[int]:
        """Every rank's batch size (one int per rank), so ranks may hold different batch sizes."""
        if not self.enabled:
            return [batch]
        out = [torch.zeros(1, dtype=torch.int64, device=device) for _ in range(self.size)]
        tdist.all_gather(
            out, torch.tensor([batch], dtype=torch.int64, device=device), group=self.group
        )
        return [int(s) for s in out]

    def gather(self, t: Tensor, sizes: list[int]) -> Tensor:
        """Rows of ``t`` from every rank, in rank order
        (padded to the largest batch on the wire)."""
        if not self.enabled:
            return t
        width = max(sizes)
        padded = t.new_zeros((width, *t.shape[1:]))
        padded[: t.shape[0]] = t
        parts = [torch.empty_like(padded) for _ in range(self.size)]
        tdist.all_gather(parts, padded.contiguous(), group=self.group)
        return torch.cat([p[:n] for p, n in zip(parts, sizes, strict=True)])


class GatherRows(torch.autograd.Function):
    """All-gather of embeddings; backward sums the gradient over ranks, keeps this rank's rows
    and multiplies by the world size (DDP then averages the backbone's gradients)."""

    @staticmethod
    def forward(ctx: Any, x: Tensor, comm: Comm, sizes: list[int]) -> Tensor:  # type: ignore[override]
        ctx.comm, ctx.sizes = comm, sizes
        return comm.gather(x, sizes)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None]:  # type: ignore[override]
        comm, sizes = ctx.comm, ctx.sizes
        if not comm.enabled:
            return grad, None, None
        grad = comm.all_reduce(grad.contiguous().clone())
        start = sum(sizes[: comm.rank])
        return grad[start : start + sizes[comm.rank]] * comm.size, None, None


class DistSoftmaxCE(torch.autograd.Function):
    """``mean_i [log Σ_all shards exp z_ic - z_{i,t_i}]`` from this shard's logits (N, K).

    ``col[i]`` is the column of sample i's target in this shard, -1 when another shard holds it.
    Masked logits (-∞) get probability 0 and gradient 0. ``stats`` (a dict, optional) receives
    ``"top1"``: (N,) bool, whether each target's logit is the largest of all shards' samples.
    """

    @staticmethod
    def forward(ctx: Any, z: Tensor, col: Tensor, comm: Comm, stats: dict | None = None) -> Tensor:  # type: ignore[override]
        n = z.shape[0]
        with torch.no_grad():
            zmax = z.amax(dim=1) if z.shape[1] else z.new_full((n,), float("-inf"))
            comm.all_reduce(zmax, "max")
            p = (z - zmax[:, None]).exp_()
            total = comm.all_reduce(p.sum(dim=1))
            has = col >= 0
            rows = has.nonzero().squeeze(1)
            target = z.new_zeros(n)
            target[rows] = z[rows, col[rows]]
            comm.all_reduce(target)
            loss = (total.log() + zmax - target).mean()
            if stats is not None:
                stats["top1"] = target >= zmax
            p.div_(total[:, None])
        ctx.save_for_backward(p, rows, col)
        ctx.used = False
        return loss

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None, None, None]:  # type: ignore[override]
        if ctx.used:  # the probabilities are turned into the gradient in place
            raise RuntimeError("the Partial FC loss can be back-propagated once (no retain_graph)")
        ctx.used = True
        p, rows, col = ctx.saved_tensors
        p[rows, col[rows]] -= 1.0
        return p.mul_(grad / p.shape[0]), None, None, None
