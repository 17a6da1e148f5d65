"""Lazy row optimisers: Adam / AdamW / SGD applied only to the class rows a step sampled.

A dense optimiser over a 10⁷-class head keeps a gradient and two moments for every row and
touches all of them every step. Here the head (a :class:`RowStore`, e.g.
:class:`~placecell.models.partial_fc.head.PartialFCHead`) hands over, per step, the rows it sampled
and their gradient; the optimiser gathers those rows' state, updates them and scatters them
back. The per-row state lives in the store (so it moves with ``.to()``, is saved with the
head's ``state_dict()`` and is re-sharded with it); it is allocated for every row but only
sampled rows are read or written.

Bytes per class at width ``D`` (fp32): Adam ``4D`` weights + ``8D`` moments + 4 (int32 step)
= 6,148 B at D = 512; SGD with momentum ``8D`` + 4. The dense ``nn.Linear`` + ``torch.optim.Adam``
head costs ``16D`` (weights, gradient, two moments) = 8 KiB.

The optimiser consumes the gradient: its memory is reused for the update.

**Bias correction with per-row step counts (the lazy choice).** Each row counts the steps in
which it was *sampled* and uses that count ``t_c`` in Adam's corrections ``1 - β^t_c``. So a row
sees exactly Adam, as if the steps that skipped it did not exist (TensorFlow's LazyAdam). torch's
:class:`~torch.optim.SparseAdam` instead keeps one step count per tensor: a row first touched at
step 1000 then gets corrections ≈ 1 on moments that hold one gradient, and its first update is
``(1-β1)/sqrt(1-β2) ≈ 3.2×`` Adam's. Moments of unsampled rows do not decay, and weight decay
is applied only to sampled rows (lazy as well). With every row sampled every step (Partial FC's
``sample_rate = 1``) all of this is exactly ``torch.optim.Adam`` / ``AdamW`` / ``SGD``.

The optimisers subclass :class:`torch.optim.Optimizer` only so that learning-rate schedulers
(``LambdaLR`` …) can drive ``param_groups[0]["lr"]``; their one "parameter" is an empty
placeholder, the rows are always read from the store.

Example::

    >>> import torch
    >>> from placecell.models.partial_fc import PartialFCHead, RowAdam
    >>> head = PartialFCHead(8, 50, neighbours=torch.full((50, 0), -1), sample_rate=0.2, seed=0)
    >>> opt = RowAdam(head, lr=1e-2)
    >>> before = head.weight.clone()
    >>> head(torch.randn(4, 8), torch.tensor([1, 2, 3, 4])).backward()
    >>> opt.step()
    >>> moved = (head.weight != before).any(dim=1)
    >>> # the positives moved, most rows did not
    >>> bool(moved[[1, 2, 3, 4]].all()), int(moved.sum()) < 50
    (True, True)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from torch import Tensor


@dataclass
class RowBatch:
    """The rows one step touched: ``index`` (local row ids, ``None`` = all rows) and ``rows``,
    a leaf tensor (K, width) holding their values whose ``.grad`` the backward pass fills."""

    index: Tensor | None
    rows: Tensor


class RowStore(Protocol):
    """What a row optimiser needs from a head."""

    rows: Tensor  # (num_local, width)
    slot_names: list[str]

    def add_slot(self, name: str, dtype: torch.dtype, per_column: bool) -> Tensor: ...

    def slot(self, name: str) -> Tensor: ...

    def take_batch(self) -> RowBatch | None: ...


class RowOptimizer(torch.optim.Optimizer):
    """Base class: gathers the sampled rows' state, calls :meth:`update`, scatters it back.

    Subclasses name their per-row state in ``slots`` as ``(name, per_column)``: per-column
    slots have the rows' shape and dtype, the others are one int32 per row.
    """

    slots: tuple[tuple[str, bool], ...] = ()

    def __init__(self, store: RowStore, defaults: dict[str, Any]) -> None:
        if not float(defaults["lr"]) >= 0:
            raise ValueError(f"learning rate must be >= 0, got {defaults['lr']!r}")
        super().__init__([torch.empty(0)], defaults)  # placeholder, see the module docstring
        self.store = store
        taken = [n for n, _ in self.slots if n in store.slot_names]
        if taken:
            raise ValueError(f"this head already has row state {taken}: one row optimiser per head")
        for name, per_column in self.slots:
            store.add_slot(name, store.rows.dtype if per_column else torch.int32, per_column)

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        """Apply the update to the rows of the last forward pass (a no-op if it had no gradient)."""
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        batch = self.store.take_batch()
        if batch is None or batch.rows.grad is None:
            return loss
        values, grad = batch.rows.detach(), batch.rows.grad
        group, names = self.param_groups[0], [n for n, _ in self.slots]
        if batch.index is None:  # every row: ``values`` shares the store's memory, update in place
            self.update(values, grad, {n: self.store.slot(n) for n in names}, group)
            return loss
        # One pass over the whole sample: on a loaded CPU, chunks of 4096 rows (cache-sized)
        # measured 3x slower, the per-op cost outweighing the cache gain.
        idx = batch.index
        state = {n: self.store.slot(n).index_select(0, idx) for n in names}
        self.update(values, grad, state, group)
        self.store.rows.index_copy_(0, idx, values)
        for name in names:
            self.store.slot(name).index_copy_(0, idx, state[name])
        return loss

    def update(
        self, values: Tensor, grad: Tensor, state: dict[str, Tensor], group: dict[str, Any]
    ) -> None:
        """Update ``values`` (k, width) and ``state`` in place; ``grad`` may be overwritten."""
        raise NotImplementedError


class RowAdam(RowOptimizer):
    """Adam (``decoupled=True``: AdamW) with a step count per row; see the module docstring."""

    slots = (("exp_avg", True), ("exp_avg_sq", True), ("step", False))

    def __init__(
        self,
        store: RowStore,
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
        decoupled: bool = False,
    ) -> None:
        if not (0.0 <= betas[0] < 1.0 and 0.0 <= betas[1] < 1.0):
            raise ValueError(f"Adam betas must lie in [0, 1), got {betas}")
        if eps < 0 or weight_decay < 0:
            raise ValueError(f"eps and weight_decay must be >= 0, got {eps}, {weight_decay}")
        defaults = {
            "lr": lr,
            "betas": tuple(betas),
            "eps": eps,
            "weight_decay": weight_decay,
            "decoupled": decoupled,
        }
        super().__init__(store, defaults)

    def update(
        self, values: Tensor, grad: Tensor, state: dict[str, Tensor], group: dict[str, Any]
    ) -> None:
        lr, (b1, b2), eps, wd = group["lr"], group["betas"], group["eps"], group["weight_decay"]
        m, v, step = state["exp_avg"], state["exp_avg_sq"], state["step"]
        step += 1
        if wd and group["decoupled"]:
            values.mul_(1.0 - lr * wd)
        elif wd:
            grad.add_(values, alpha=wd)
        m.lerp_(grad, 1.0 - b1)
        v.mul_(b2).addcmul_(grad, grad, value=1.0 - b2)
        t = step.to(torch.float64)[:, None]  # corrections in double, as torch computes its scalars
        step_size = (lr / (1.0 - torch.pow(b1, t))).to(values.dtype)
        bc2_sqrt = torch.sqrt(1.0 - torch.pow(b2, t)).to(values.dtype)
        update = torch.sqrt(v, out=grad).div_(bc2_sqrt).add_(eps)  # the gradient's memory, reused
        torch.div(m, update, out=update)
        values.addcmul_(update, step_size, value=-1.0)


class RowSGD(RowOptimizer):
    """SGD with optional (Nesterov) momentum; a row's buffer starts at its first gradient,
    as in torch."""

    def __init__(
        self,
        store: RowStore,
        lr: float = 0.1,
        momentum: float = 0.9,
        dampening: float = 0.0,
        weight_decay: float = 0.0,
        nesterov: bool = False,
    ) -> None:
        if momentum < 0 or weight_decay < 0:
            raise ValueError(
                f"momentum and weight_decay must be >= 0, got {momentum}, {weight_decay}"
            )
        if nesterov and (momentum <= 0 or dampening != 0):
            raise ValueError("Nesterov momentum needs momentum > 0 and dampening = 0")
        # Plain SGD keeps no per-row state at all.
        self.slots = (("momentum_buffer", True), ("step", False)) if momentum > 0 else ()
        defaults = {
            "lr": lr,
            "momentum": momentum,
            "dampening": dampening,
            "weight_decay": weight_decay,
            "nesterov": nesterov,
        }
        super().__init__(store, defaults)

    def update(
        self, values: Tensor, grad: Tensor, state: dict[str, Tensor], group: dict[str, Any]
    ) -> None:
        lr, mu, wd = group["lr"], group["momentum"], group["weight_decay"]
        if wd:
            grad.add_(values, alpha=wd)
        if mu > 0:
            buf, step = state["momentum_buffer"], state["step"]
            first = step == 0
            buf.mul_(mu).add_(grad, alpha=1.0 - group["dampening"])
            buf[first] = grad[first]
            step += 1
            grad = grad.add(buf, alpha=mu) if group["nesterov"] else buf
        values.add_(grad, alpha=-lr)


__all__ = ["RowAdam", "RowBatch", "RowOptimizer", "RowSGD", "RowStore"]
