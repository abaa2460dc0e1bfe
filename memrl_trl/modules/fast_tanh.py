"""tanh as 2σ(2x) − 1 with tanh's own backward: the ``policy.activation=fast_tanh`` of the MLP policies.

On CPUs where ``torch.tanh`` is slow next to ``torch.sigmoid`` (on the AMD EPYC machine the benchmarks ran on:
128 against 38 µs for a 400 × 64 tensor in one measurement), 2σ(2x) − 1 computes the same function in about half
the time. The backward is tanh's own kernel, g·(1 − y²) from the saved output y, in one node instead of autograd's
three (the scale, the sigmoid and the shift); it is itself differentiable, so second-order MAML works through it.

It is not a relative-accuracy tanh: σ's rounding carries through the shift, so the error is absolute, at most
about 2.4·10⁻⁷ (2 ulp of 1.0) in float32 wherever tanh is (a test checks this against float64), and relative errors
near 0 are larger than torch.tanh's. For hidden units that feed a linear layer only the absolute error matters.
Its floats differ from ``torch.tanh``'s, so a run with it has other numbers than the same run with ``tanh``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["FastTanh", "fast_tanh"]


class _FastTanh(torch.autograd.Function):
    """y = 2σ(2x) − 1; dy/dx = 1 − y² (torch.tanh's backward formula, from the output)."""

    generate_vmap_rule = True

    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:
        # 2x is exact; the in-place scale and shift reuse σ's output instead of allocating two more tensors
        return torch.sigmoid(x * 2).mul_(2).sub_(1)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        # torch.tanh's own backward kernel, g·(1 − y²) in one pass (three separate ops cost twice the forward's
        # saving); aten defines its derivative, so the backward is itself differentiable
        return torch.ops.aten.tanh_backward(grad, y)


def fast_tanh(x: torch.Tensor) -> torch.Tensor:
    """tanh(x) computed as 2σ(2x) − 1, with an absolute error of at most ~2.4·10⁻⁷ in float32 (module docstring)."""
    if not torch.is_grad_enabled():
        return _FastTanh.forward(x)         # a rollout under no_grad: no autograd node to build
    return _FastTanh.apply(x)


class FastTanh(nn.Module):
    """:func:`fast_tanh` as a module, for ``nn.Sequential`` (``nn.Tanh``'s counterpart)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return fast_tanh(x)
