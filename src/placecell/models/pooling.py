"""The last shared-MLP layer fused: BatchNorm → ReLU → max over the ball, computed at the maximum.

Textbook order, for the pre-activations ``z`` (G balls × K neighbours × C channels):
``f_g = max_k ReLU(γ (z_gk - μ) / σ + β)`` with ``μ, σ`` over all G·K rows. That writes and
stores two more (G·K, C) tensors and runs three passes back. Per channel the map
``z ↦ ReLU(γ (z - μ)/σ + β)`` is monotone — increasing when ``γ > 0``, decreasing when ``γ < 0`` —
so the same result comes from the extreme of ``z`` alone:

1. the caller multiplies the last linear layer by ``s = sign γ``, so ``z' = s z`` and the wanted
   extreme is always ``max_k z'`` (and ``γ (z - μ) = |γ| (z' - μ')``);
2. ``μ', σ²`` — batch statistics of ``z'`` over all rows (training) or the running ones;
3. ``f_g = ReLU(|γ| (max_k z'_gk - μ') / σ + β)`` — BatchNorm and ReLU on G rows, not G·K.

Backward is BatchNorm's formula with a gradient that is non-zero only at the arg-max rows:
``∂L/∂z'_i = a (g_i - Σg / M - x̂_i Σ g x̂ / M)``, ``a = |γ| / σ``, ``M = G·K``; the dense part is
affine in ``z'`` (one pass), the sparse part a scatter. Running statistics are kept in ``z`` space,
so the BatchNorm module's state means what it always means. Outputs and gradients equal the
textbook order (ties in the max send the gradient to one of the tied rows, a valid subgradient).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn


def bn_sign(bn: nn.BatchNorm1d) -> Tensor:
    """``sign γ`` with 0 counted as +1; the last linear layer is multiplied by it."""
    w = bn.weight.detach()
    return torch.where(w < 0, -torch.ones_like(w), torch.ones_like(w))


class _NormReluMax(torch.autograd.Function):
    """``ReLU(|γ| (max_k z - μ) σ⁻¹ + β)`` with BatchNorm's backward through the arg-max rows."""

    @staticmethod
    def forward(
        ctx: Any,
        z: Tensor,
        gamma_abs: Tensor,
        beta: Tensor,
        mean: Tensor,
        invstd: Tensor,
        dense: bool,
    ) -> Tensor:
        if ctx.needs_input_grad[0]:
            zmax, idx = z.max(dim=1)  # (G, C); the arg-max rows receive the gradient
        else:  # inference: no indices needed, and amax is ~4x faster than max with indices
            zmax, idx = z.amax(dim=1), None
        xhat = (zmax.to(mean.dtype) - mean) * invstd
        out = torch.relu(gamma_abs * xhat + beta)
        ctx.dense = dense
        ctx.shape = z.shape
        ctx.save_for_backward(z if dense else None, idx, xhat, out, gamma_abs, mean, invstd)
        return out

    @staticmethod
    def backward(ctx: Any, g_out: Tensor) -> tuple[Tensor | None, ...]:
        z, idx, xhat, out, gamma_abs, mean, invstd = ctx.saved_tensors
        g_p = g_out * (out > 0)
        grad_beta = g_p.sum(0)
        grad_gamma = (g_p * xhat).sum(0)
        if not ctx.needs_input_grad[0]:
            return None, grad_gamma, grad_beta, None, None, None
        a = gamma_abs * invstd
        g, k, c = ctx.shape
        if ctx.dense:  # batch statistics: every row moves μ and σ
            m = g * k
            slope = -a * invstd * grad_gamma / m
            offset = -a * grad_beta / m - slope * mean
            grad_z = torch.addcmul(offset.to(z.dtype), z, slope.to(z.dtype))
        else:
            grad_z = torch.zeros(ctx.shape, dtype=g_out.dtype, device=g_out.device)
        # the arg-max rows: one per (ball, channel), so a flat index_add_ (scatter_add_ on a
        # bfloat16 (G, K, C) tensor converts it to float32 and back, 4x slower)
        flat = (torch.arange(g, device=idx.device).unsqueeze(1) * k + idx) * c
        flat += torch.arange(c, device=idx.device)
        grad_z.view(-1).index_add_(0, flat.view(-1), (a * g_p).to(grad_z.dtype).view(-1))
        return grad_z, grad_gamma, grad_beta, None, None, None


def bn_relu_max(z: Tensor, bn: nn.BatchNorm1d, sign: Tensor) -> Tensor:
    """``max_k ReLU(BN(s z'))`` for ``z'`` (G, K, C) made with the sign-multiplied last
    layer → (G, C)."""
    g, k, c = z.shape
    if bn.training:
        with torch.no_grad():
            mean, var = torch.batch_norm_update_stats(z.reshape(g * k, c), None, None, 0.0)
            wide = torch.promote_types(z.dtype, torch.float32)
            mean, var = mean.to(wide), var.to(wide)
            m = g * k
            bn.num_batches_tracked.add_(1)
            mom = bn.momentum if bn.momentum is not None else 1.0 / float(bn.num_batches_tracked)
            bn.running_mean.mul_(1 - mom).add_(sign * mean, alpha=mom)
            bn.running_var.mul_(1 - mom).add_(var * (m / max(m - 1, 1)), alpha=mom)
    else:
        mean, var = sign * bn.running_mean, bn.running_var
    invstd = torch.rsqrt(var + bn.eps)
    if not torch.is_grad_enabled():  # the forward alone, in plain ops (tracers can export it)
        xhat = (z.amax(dim=1).to(mean.dtype) - mean) * invstd
        return torch.relu(bn.weight.abs() * xhat + bn.bias)
    return _NormReluMax.apply(z, bn.weight.abs(), bn.bias, mean, invstd, bn.training)
