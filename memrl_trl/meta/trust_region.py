"""The pieces of a TRPO step (Schulman et al. 2015), as pytorch-maml-rl's MAML-TRPO uses them.

* :func:`conjugate_gradient`: x ≈ H⁻¹ b from Hessian-vector products only (``maml_rl/utils/optimization.py``);
* :func:`kl_fisher_product`: F v, the Hessian of a mean KL(π_φ ‖ π_old) at φ = φ_old, without forming F;
* :func:`scale_to_trust_region`: the step s = x / √(xᵀHx / 2δ), so that the quadratic model of the KL is δ;
* :func:`backtracking_line_search`: the first s·ρ^k (k < ``max_steps``) whose loss improves and whose KL stays
  below δ, else no step.

They work on flat vectors (``torch.cat`` of the parameters' leaves), as the peers' ``parameters_to_vector``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

__all__ = ["TrustRegion", "backtracking_line_search", "conjugate_gradient", "kl_fisher_product",
           "scale_to_trust_region"]


@dataclass(frozen=True)
class TrustRegion:
    """The settings of a trust-region step (pytorch-maml-rl's defaults on 2-D navigation and HalfCheetah).

    Attributes:
        max_kl: δ, the bound on the mean KL between the policies before and after the step (max-kl).
        cg_iters: conjugate-gradient iterations (cg-iters).
        cg_damping: d in (H + d I) x = g (cg-damping).
        ls_max_steps: line-search steps before the step is given up (ls-max-steps).
        ls_backtrack_ratio: ρ, the step shrinks by it at each line-search step (ls-backtrack-ratio).
    """

    max_kl: float = 1e-2
    cg_iters: int = 10
    cg_damping: float = 1e-5
    ls_max_steps: int = 15
    ls_backtrack_ratio: float = 0.8

    def __post_init__(self):
        if not self.max_kl > 0:
            raise ValueError(f"algo.max_kl (the trust region's δ) must be > 0; got {self.max_kl!r}.")
        if int(self.cg_iters) != self.cg_iters or self.cg_iters < 1:
            raise ValueError(f"algo.cg_iters must be an integer >= 1; got {self.cg_iters!r}.")
        if not self.cg_damping >= 0:
            raise ValueError(f"algo.cg_damping must be >= 0; got {self.cg_damping!r}.")
        if int(self.ls_max_steps) != self.ls_max_steps or self.ls_max_steps < 1:
            raise ValueError(f"algo.ls_max_steps must be an integer >= 1; got {self.ls_max_steps!r}.")
        if not 0 < self.ls_backtrack_ratio < 1:
            raise ValueError(f"algo.ls_backtrack_ratio must be in (0, 1); got {self.ls_backtrack_ratio!r}.")


def conjugate_gradient(hvp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int = 10,
                       residual_tol: float = 1e-10) -> torch.Tensor:
    """x ≈ A⁻¹ b for a symmetric positive definite A given as ``hvp(v) = A v`` (``iters`` CG iterations at most,
    stopping once ‖r‖² < ``residual_tol``), as pytorch-maml-rl's ``conjugate_gradient``."""
    p, r = b.clone().detach(), b.clone().detach()
    x = torch.zeros_like(b)
    rdotr = torch.dot(r, r)
    for _ in range(int(iters)):
        z = hvp(p).detach()
        v = rdotr / torch.dot(p, z)
        x += v * p
        r -= v * z
        new = torch.dot(r, r)
        p = r + (new / rdotr) * p
        rdotr = new
        if rdotr.item() < residual_tol:
            break
    return x.detach()


def kl_fisher_product(kl: torch.Tensor, params: list[torch.Tensor]) -> Callable[[list[torch.Tensor]], list]:
    """``v ↦ ∇²_φ kl · v`` for a KL(π_φ ‖ π_old) evaluated at φ = φ_old (``params``, leaves with gradients).

    At φ_old the KL's gradient is 0 and its Hessian is the Fisher information F of π_φ_old on the states it was
    evaluated on; the product is one more backward pass through ∇kl (built once, with ``create_graph``).
    """
    grads = torch.autograd.grad(kl, params, create_graph=True)

    def product(v: list[torch.Tensor]) -> list[torch.Tensor]:
        return list(torch.autograd.grad(grads, params, grad_outputs=v, retain_graph=True))

    return product


def scale_to_trust_region(direction: torch.Tensor, hvp: Callable[[torch.Tensor], torch.Tensor],
                          max_kl: float) -> torch.Tensor:
    """``direction`` scaled so that the quadratic model of the KL, ½ sᵀ H s, equals ``max_kl``."""
    shs = 0.5 * torch.dot(direction, hvp(direction))
    return direction * torch.sqrt(max_kl / shs)


def backtracking_line_search(evaluate: Callable[[float], tuple[float, float]], old_loss: float, max_kl: float,
                             max_steps: int = 15, ratio: float = 0.8) -> tuple[float | None, int, float, float]:
    """The first step fraction ρ^k, k < ``max_steps``, whose ``evaluate(fraction) = (loss, kl)`` has
    loss < ``old_loss`` and kl < ``max_kl``: (fraction or ``None`` when none was accepted, the steps tried, its loss,
    its kl). ``evaluate`` leaves the parameters at that fraction; the caller restores them when ``None``."""
    fraction, loss, kl = 1.0, old_loss, 0.0
    for k in range(int(max_steps)):
        loss, kl = evaluate(fraction)
        if loss - old_loss < 0.0 and kl < max_kl:
            return fraction, k + 1, loss, kl
        fraction *= ratio
    return None, int(max_steps), loss, kl
