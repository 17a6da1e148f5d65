"""Partial FC for the masked loss: a sharded, sampled class head for 10⁶–10⁸ cells.

A 1 m grid over a city is 10⁷–10⁸ classes; the dense decoder (``D × C`` weights, their gradient
and Adam's two moments, 8 KiB per class at 512-d) no longer fits (the paper's §5.3 / §5.7). This
head follows insightface's Partial FC: the class rows are split over the ranks of a
``torch.distributed`` group (contiguous ranges, :func:`shard_range`), each step uses only the
batch's positives plus a random sample of each shard, and the softmax is computed with
batch-sized collectives. The rows are plain tensors updated by a lazy row optimiser
(:mod:`placecell.models.partial_fc.sparse_optim`), never by a dense optimiser.

One step, with W ranks, local batch B, global batch N = Σ B_r, shard S_r of rank r:

1. gather the embeddings E (N × D) and labels t (N) of all ranks (all-gather, N·D floats);
2. sample: the positives t_i in S_r, the "spatially hard" ring (cells at distance r+1 of each
   t_i, optional), and each other row of S_r with probability ``sample_rate``;
3. logits over the sampled rows c: ``z_ic = w_c·e_i + b_c`` (margin ``"none"``), or
   ``s·cos θ_ic`` with CosFace ``cos θ - m`` / ArcFace ``cos(θ + m)`` on ``c = t_i``;
4. mask *inside the sample*: ``z_ic = -∞`` for every sampled c within ``r`` cells of t_i
   (``c ≠ t_i``); other samples' positives are in the sample and are masked too when they
   neighbour t_i;
5. distributed softmax: ``μ_i = max_r max_c z_ic`` (all-reduce MAX, N floats),
   ``Z_i = Σ_r Σ_c exp(z_ic - μ_i)`` (all-reduce SUM, N floats), the target logit
   (all-reduce SUM, N floats); ``ℓ_i = log Z_i + μ_i - z_{i,t_i}``; the loss is ``mean_i ℓ_i``;
6. backward: ``∂L/∂z_ic = (p_ic - [c = t_i]) / N`` on each shard; ``∂L/∂E`` is summed over the
   ranks (all-reduce, N·D floats) and each rank keeps its own rows, times W, so that DDP's
   averaging of the backbone's gradients gives the gradient of the global mean loss. The
   sampled rows get ``∂L/∂w`` and the row optimiser updates only them.

No collective grows with the number of classes. With ``sample_rate = 1`` and one process this
is exactly a dense :class:`~placecell.models.decoders.LinearHead` / ``NormalizedHead`` followed by
:class:`~placecell.losses.MaskedCrossEntropy`. In ``eval()`` mode every row is used (exact loss).
The head is meant to stay outside the DDP-wrapped model (it has its own sharded checkpoint).

Example::

    >>> import torch
    >>> from placecell.models.partial_fc import PartialFCHead, RowAdam
    >>> from placecell.models.partial_fc.scale_layouts import grid_layout
    >>> space = grid_layout(2_000, maps=2, seed=0)
    >>> head = PartialFCHead.from_space(space, dim=16, radius=1, sample_rate=0.1, margin="cosface")
    >>> opt = RowAdam(head, lr=1e-3)
    >>> emb, labels = torch.randn(8, 16, requires_grad=True), torch.arange(0, 800, 100)
    >>> loss = head(emb, labels)
    >>> loss.backward(); opt.step()
    >>> bool(loss > 0), emb.grad.shape, 0.05 < len(head.last_class_ids) / 2_000 < 0.2
    (True, torch.Size([8, 16]), True)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from placecell.losses import DEFAULT_MARGIN, Margin, apply_margin
from placecell.models.partial_fc.dist import Comm, DistSoftmaxCE, GatherRows
from placecell.models.partial_fc.shards import FORMAT, check_shard, shard_range
from placecell.models.partial_fc.sparse_optim import RowBatch
from placecell.places.labels import ClassSpace

_INIT_CHUNK = 16384  # rows initialised from one seed: the init does not depend on the sharding
_MASK64 = (1 << 64) - 1


def _mix(*values: int) -> int:
    """A 63-bit seed from integers (splitmix64 steps): per-chunk and per-step generator seeds."""
    h = 0x9E3779B97F4A7C15
    for v in values:
        h = (h ^ (v & _MASK64)) * 0xBF58476D1CE4E5B9 & _MASK64
        h = (h ^ (h >> 31)) * 0x94D049BB133111EB & _MASK64
    return h >> 1


def _as_table(table: Tensor | np.ndarray, num_classes: int, what: str) -> Tensor:
    """A (C, M) int32 CPU neighbour table, validated (int32 halves the replicated memory)."""
    t = torch.as_tensor(table)
    if t.dim() != 2 or t.shape[0] != num_classes or t.dtype not in (torch.int32, torch.int64):
        raise ValueError(
            f"{what} must be an integer table ({num_classes}, M) padded with -1, got "
            f"{tuple(t.shape)} {t.dtype}; build it with ClassSpace.neighbour_table(r)"
        )
    if t.numel() and (int(t.min()) < -1 or int(t.max()) >= num_classes):
        raise ValueError(f"{what} ids must lie in -1..{num_classes - 1}")
    return t.to(
        device="cpu", dtype=torch.int32 if num_classes < 2**31 else torch.int64
    ).contiguous()


class PartialFCHead(nn.Module):
    """This rank's shard of the class rows, and the sampled masked softmax loss over all shards.

    ``forward(emb (B, D), labels (B,)) -> loss`` (the mean over the global batch). The rows
    are ``(num_local, D)``, with a bias column ``D`` when ``bias`` (default: margin ``"none"``,
    as ``nn.Linear``). ``neighbours`` is ``ClassSpace.neighbour_table(r)``; ``hard_neighbours``
    (the table at ``r + 1``) switches on spatially hard negatives. ``group``: the process group
    (default: the global group when one is initialised, else a single process).
    """

    def __init__(
        self,
        dim: int,
        num_classes: int,
        neighbours: Tensor | np.ndarray,
        *,
        sample_rate: float = 1.0,
        margin: Margin = "none",
        scale: float = 64.0,
        m: float | None = None,
        bias: bool | None = None,
        hard_neighbours: Tensor | np.ndarray | None = None,
        seed: int = 0,
        group: Any = None,
    ) -> None:
        super().__init__()
        if dim < 1 or num_classes < 1:
            raise ValueError(f"dim and num_classes must be >= 1, got {dim}, {num_classes}")
        if not 0.0 < sample_rate <= 1.0:
            raise ValueError(f"sample_rate must lie in (0, 1], got {sample_rate}")
        if margin not in ("none", "cosface", "arcface"):
            raise ValueError(f"margin must be 'none', 'cosface' or 'arcface', got {margin!r}")
        self.comm = Comm(group)
        if num_classes < self.comm.size:
            raise ValueError(f"{num_classes} classes cannot be sharded over {self.comm.size} ranks")
        self.dim, self.num_classes, self.sample_rate = (
            int(dim),
            int(num_classes),
            float(sample_rate),
        )
        self.margin: Margin = margin
        self.scale = float(scale)
        self.m = float(m if m is not None else DEFAULT_MARGIN.get(margin, 0.0))
        self.has_bias = (margin == "none") if bias is None else bool(bias)
        if self.has_bias and margin != "none":
            raise ValueError("a bias only makes sense with margin 'none' (cosine logits have none)")
        self.seed = int(seed)
        self.neighbours = _as_table(neighbours, num_classes, "neighbours")
        self.hard_neighbours = (
            None
            if hard_neighbours is None
            else _as_table(hard_neighbours, num_classes, "hard_neighbours")
        )
        self.class_start, self.class_stop = shard_range(num_classes, self.comm.size, self.comm.rank)
        self.register_buffer("rows", self._init_rows(), persistent=False)
        self.slot_names: list[str] = []
        self.steps = 0  # training forwards so far: seeds the sampling, saved with the head
        self._last_index: Tensor | None = None
        self.last_top1: Tensor | None = (
            None  # this rank's samples whose target won among the sampled, unmasked rows
        )
        self._batch: RowBatch | None = None
        self._gen: torch.Generator | None = None

    @classmethod
    def from_space(
        cls,
        space: ClassSpace,
        dim: int,
        radius: int = 1,
        hard_negatives: bool = False,
        **kwargs: Any,
    ) -> PartialFCHead:
        """A head over ``space`` masking classes within ``radius`` cells (and, with
        ``hard_negatives``, always sampling the ring at ``radius + 1``)."""
        hard = space.neighbour_table(radius + 1) if hard_negatives else None
        return cls(
            dim, space.num_classes, space.neighbour_table(radius), hard_neighbours=hard, **kwargs
        )

    # rows and their optimiser state --------------------------------------------------------
    @property
    def num_local(self) -> int:
        return self.class_stop - self.class_start

    @property
    def width(self) -> int:
        return self.dim + int(self.has_bias)

    @property
    def weight(self) -> Tensor:
        """This shard's class centres (num_local, D) (a view of :attr:`rows`)."""
        return self.rows[:, : self.dim]

    @property
    def bias(self) -> Tensor | None:
        return self.rows[:, self.dim] if self.has_bias else None

    def _init_rows(self) -> Tensor:
        """Rows ``[class_start, class_stop)`` of the full matrix; chunk k comes from seed (seed, k),
        so a head sharded over any number of ranks starts from the same matrix."""
        out = torch.empty(self.num_local, self.width)
        bound = 1.0 / math.sqrt(self.dim)  # nn.Linear's default init; cosine heads: N(0, 0.01)
        for k in range(self.class_start // _INIT_CHUNK, -(-self.class_stop // _INIT_CHUNK)):
            lo, hi = k * _INIT_CHUNK, (k + 1) * _INIT_CHUNK
            gen = torch.Generator().manual_seed(_mix(self.seed, k))
            if self.margin == "none":
                block = (
                    torch.rand(_INIT_CHUNK, self.width, generator=gen).mul_(2 * bound).sub_(bound)
                )
            else:
                block = torch.randn(_INIT_CHUNK, self.width, generator=gen).mul_(0.01)
            a, b = max(lo, self.class_start), min(hi, self.class_stop)
            out[a - self.class_start : b - self.class_start] = block[a - lo : b - lo]
        return out

    def add_slot(self, name: str, dtype: torch.dtype, per_column: bool) -> Tensor:
        """Allocate a per-row optimiser state (zeros), kept and saved with the rows."""
        if name in self.slot_names:
            raise ValueError(
                f"this head already has a '{name}' row state: one row optimiser per head"
            )
        shape = (self.num_local, self.width) if per_column else (self.num_local,)
        self.register_buffer(
            f"slot_{name}",
            torch.zeros(shape, dtype=dtype, device=self.rows.device),
            persistent=False,
        )
        self.slot_names.append(name)
        return self.slot(name)

    def slot(self, name: str) -> Tensor:
        return getattr(self, f"slot_{name}")

    @property
    def last_batch(self) -> RowBatch | None:
        """The rows of the last forward (``.rows.grad`` after backward) until the
        optimiser steps."""
        return self._batch

    @property
    def last_class_ids(self) -> Tensor:
        """Global class ids of the rows the last forward used (this shard's sample)."""
        idx = self._last_index
        if idx is None:
            return torch.arange(self.class_start, self.class_stop, device=self.rows.device)
        return idx + self.class_start

    def take_batch(self) -> RowBatch | None:
        """The rows of the last forward and their gradient, handed to the optimiser once."""
        batch, self._batch = self._batch, None
        return batch

    def state_bytes(self) -> int:
        """Bytes of this shard's persistent state: rows plus optimiser slots."""
        return sum(
            t.numel() * t.element_size()
            for t in [self.rows, *(self.slot(n) for n in self.slot_names)]
        )

    def table_bytes(self) -> int:
        """Bytes of the neighbour tables (replicated on every rank, kept in host memory)."""
        tables = [t for t in (self.neighbours, self.hard_neighbours) if t is not None]
        return sum(t.numel() * t.element_size() for t in tables)

    # the step -------------------------------------------------------------------------------
    def forward(self, emb: Tensor, labels: Tensor) -> Tensor:
        """The masked softmax cross-entropy, averaged over the global batch (every rank's samples).

        Each forward replaces the pending sample: step the row optimiser once per forward (no
        gradient accumulation across forwards)."""
        labels = self._check(emb, labels)
        sizes = self.comm.sizes(emb.shape[0], emb.device)
        E, T = GatherRows.apply(emb, self.comm, sizes), self.comm.gather(labels, sizes)
        local_t = T - self.class_start
        mine = (local_t >= 0) & (local_t < self.num_local)
        sampled = self.training and self.sample_rate < 1.0
        index = self._sample(local_t[mine], T) if sampled else None
        if index is None:
            rows = self.rows.detach()  # shares memory: the optimiser then updates in place
            col = torch.where(mine, local_t, -1)
        else:
            rows = self.rows.index_select(0, index)
            col = torch.where(
                mine, torch.searchsorted(index, local_t.clamp(0, self.num_local - 1)), -1
            )
        self._last_index = index
        if torch.is_grad_enabled():
            rows.requires_grad_()
            self._batch = RowBatch(index, rows)
        if self.training:
            self.steps += 1
        z = self._mask(self._logits(E, rows, col), T, index)
        stats: dict[str, Tensor] = {}
        loss = DistSoftmaxCE.apply(z, col, self.comm, stats)
        start = sum(sizes[: self.comm.rank])
        self.last_top1 = stats["top1"][start : start + emb.shape[0]]
        return loss

    def _check(self, emb: Tensor, labels: Tensor) -> Tensor:
        if emb.dim() != 2 or emb.shape[1] != self.dim:
            raise ValueError(f"embeddings must be (batch, {self.dim}), got {tuple(emb.shape)}")
        if labels.shape != emb.shape[:1] or labels.dtype not in (torch.int64, torch.int32):
            raise ValueError(
                f"labels must be integer class ids ({emb.shape[0]},), "
                f"got {tuple(labels.shape)} {labels.dtype}"
            )
        if labels.numel() and (int(labels.min()) < 0 or int(labels.max()) >= self.num_classes):
            raise ValueError(
                f"labels must be class ids in 0..{self.num_classes - 1}, got "
                f"{int(labels.min())}..{int(labels.max())}; -1 marks a scan outside the training "
                "cells: drop such scans before the head"
            )
        return labels.long().to(self.rows.device)

    def _sample(self, positives: Tensor, labels: Tensor) -> Tensor:
        """Sorted local row ids: positives, the hard ring, and Bernoulli(sample_rate) negatives."""
        dev = self.rows.device
        if self._gen is None or self._gen.device != dev:
            self._gen = torch.Generator(device=dev)
        self._gen.manual_seed(_mix(self.seed, self.comm.rank, self.steps))
        keep = torch.rand(self.num_local, generator=self._gen, device=dev) < self.sample_rate
        keep[positives] = True
        if self.hard_neighbours is not None:
            cpu_t = labels.cpu()
            ring = self.hard_neighbours[cpu_t].long()
            inner = self.neighbours[cpu_t].long()
            in_ring = (ring >= 0) & ~(ring[:, :, None] == inner[:, None, :]).any(-1)
            local = ring[in_ring] - self.class_start
            keep[local[(local >= 0) & (local < self.num_local)].to(dev)] = True
        return keep.nonzero().squeeze(1)

    def _logits(self, E: Tensor, rows: Tensor, col: Tensor) -> Tensor:
        # No slicing of ``rows``: a slice's backward would write a zero-filled full-size gradient
        # per slice. The bias is a column of ``rows`` met by a column of ones in the embeddings.
        if self.margin == "none":
            return F.linear(
                torch.cat([E, E.new_ones(E.shape[0], 1)], dim=1) if self.has_bias else E, rows
            )
        cos = F.linear(F.normalize(E, dim=-1), F.normalize(rows, dim=-1))
        has = col >= 0
        if bool(has.all()):
            return apply_margin(cos, col, self.margin, self.m, self.scale)
        z = cos * self.scale  # samples whose target lives on another shard: no margin here
        if bool(has.any()):
            r = has.nonzero().squeeze(1)
            z = z.index_put((r,), apply_margin(cos[r], col[r], self.margin, self.m, self.scale))
        return z

    def _mask(self, z: Tensor, labels: Tensor, index: Tensor | None) -> Tensor:
        """``z_ic = -∞`` where sampled class c is a neighbour of sample i's target
        (never the target)."""
        if self.neighbours.shape[1] == 0 or z.shape[1] == 0:
            return z
        nb = self.neighbours[labels.cpu()].to(z.device).long()  # (N, M) global ids, -1 padded
        local = nb - self.class_start
        valid = (nb >= 0) & (nb != labels[:, None]) & (local >= 0) & (local < self.num_local)
        if index is None:
            cols = local
        else:
            cols = torch.searchsorted(index, local.clamp(0, self.num_local - 1)).clamp_(
                max=index.numel() - 1
            )
            valid &= index[cols] == local
        r, k = valid.nonzero(as_tuple=True)
        # In place: no op before needs z for its backward, and no (N, K) mask is allocated.
        return z.index_put_((r, cols[r, k]), z.new_tensor(float("-inf")))

    # checkpoints ----------------------------------------------------------------------------
    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:  # type: ignore[override]
        """This rank's shard: its class range, rows and optimiser rows (tensors by reference)."""
        if args or kwargs:
            raise TypeError(
                "PartialFCHead saves its own sharded state; "
                "keep it outside the model and outside DDP"
            )
        return {
            "format": FORMAT,
            "num_classes": self.num_classes,
            "dim": self.dim,
            "bias": self.has_bias,
            "margin": self.margin,
            "seed": self.seed,
            "steps": self.steps,
            "class_start": self.class_start,
            "class_stop": self.class_stop,
            "rows": {"weight": self.rows.detach(), **{n: self.slot(n) for n in self.slot_names}},
        }

    def load_state_dict(self, state: dict[str, Any], strict: bool = True) -> None:  # type: ignore[override]
        """Load this rank's shard (build the row optimiser first, so its state has a place)."""
        saved = check_shard(
            state,
            {"num_classes": self.num_classes, "dim": self.dim, "bias": self.has_bias},
            (self.class_start, self.class_stop),
            (self.comm.rank, self.comm.size),
            set(self.slot_names) if strict else None,
        )
        self.rows.copy_(state["rows"]["weight"])
        for name in saved & set(self.slot_names):
            self.slot(name).copy_(state["rows"][name])
        self.steps = int(state["steps"])
        self._batch = None
