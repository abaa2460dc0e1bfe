"""Exact Moreau envelopes and curvature, for checking the paper's assumptions and Theorem 1.

For task i and anchor w the Moreau envelope (Section II of the paper) is

    V_i(w) = max_θ J_i(θ) - λ/2 ‖θ - w‖²,     ∇V_i(w) = λ(θ̂_i(w) - w),

where θ̂_i(w) is the maximiser. When J_i is L-smooth and λ > L, the inner problem is (λ - L)-strongly concave,
so θ̂_i is unique and gradient ascent with step 1/(λ + L) converges to it linearly. :func:`moreau_envelope`
solves it to a tolerance with the exact oracle; :func:`max_curvature` returns the largest eigenvalue of the
exact ∇²J_i, whose supremum is the L that λ must exceed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from memrl_trl.adaptation.proximal import ProximalAscent
from memrl_trl.exact.oracle import ExactOracle
from memrl_trl.objectives.moreau import envelope_gradient, squared_distance

__all__ = ["EnvelopeResult", "max_curvature", "moreau_envelope"]


@dataclass
class EnvelopeResult:
    """Attributes:
        value: ``[n]`` V_i(w) (evaluated at the approximate maximiser).
        grad: ``[n]`` TensorDict, ∇V_i(w) = λ(θ̂_i - w).
        theta: ``[n]`` the maximisers θ̂_i.
        residual: ``[n]`` ‖∇F_i(θ̂_i)‖ where the solve stopped (≤ tol unless ``max_steps`` ran out).
        steps: ``[n]`` ascent steps taken.
    """

    value: torch.Tensor
    grad: TensorDictBase
    theta: TensorDictBase
    residual: torch.Tensor
    steps: torch.Tensor


def moreau_envelope(oracle: ExactOracle, w: TensorDictBase, lam: float, smoothness: float,
                    tol: float = 1e-5, max_steps: int = 10_000) -> EnvelopeResult:
    """V_i(w) and ∇V_i(w) for every task of ``oracle``, by ascent on the exact F_i(θ) = J_i(θ) - λ/2‖θ - w‖².

    Args:
        oracle: the exact objectives J_i (its tasks set).
        w: the anchor, unstacked (shared by every task) or task-stacked ``[n]``.
        lam: λ; must exceed ``smoothness``.
        smoothness: an upper bound L on the largest eigenvalue of ∇²J_i near the solve (e.g. from
            :func:`max_curvature`); the step is 1/(λ + L), which converges for a (λ - L)-strongly concave F_i.
        tol: stop each task once ‖∇F_i‖ ≤ tol; then ‖θ̂_i - θ*_i‖ ≤ tol/(λ - L).
        max_steps: raise if a task has not reached ``tol`` after this many steps.
    """
    if not lam > smoothness:
        raise ValueError(f"moreau_envelope needs λ > L so that the inner problem is strongly concave; got "
                         f"λ={lam}, L={smoothness}. Raise λ (algo.lam) or check the smoothness estimate.")
    n = oracle.num_tasks
    anchor = w.detach().expand(n) if not w.batch_size else w.detach()
    solver = ProximalAscent(steps=max_steps, beta=1.0 / (lam + smoothness), nu=tol)
    result = solver.solve(anchor, lambda theta: oracle.proximal_objective(theta, anchor, lam))
    residual = result.grad_norm
    if bool((residual > tol).any()):
        raise RuntimeError(f"the envelope's inner solve did not reach ‖∇F‖ ≤ {tol} in {max_steps} steps "
                           f"(residuals {residual.tolist()}); λ may not exceed the true smoothness of J: raise λ "
                           "or max_steps.")
    with torch.no_grad():
        value = oracle.expected_return(result.theta) - 0.5 * lam * squared_distance(result.theta, anchor)
    return EnvelopeResult(value=value, grad=envelope_gradient(result.theta, anchor, lam), theta=result.theta,
                          residual=residual, steps=result.steps)


def max_curvature(oracle: ExactOracle, params: TensorDictBase, max_params: int = 5_000) -> torch.Tensor:
    """The largest eigenvalue of the exact Hessian ∇²J_i at ``params``, for every task: ``[n]``.

    The full Hessian of the flattened parameters (so meant for small policies, e.g. the tabular one); the
    supremum of this over θ-space is the smoothness constant L of the paper's assumption (λ > L).

    Args:
        oracle: the exact objectives J_i.
        params: the policy parameters, unstacked (the same θ for every task) or task-stacked ``[n]``.
        max_params: refuse larger parameter vectors (the Hessian has their square as entries).
    """
    n = oracle.num_tasks
    stacked = params.detach().expand(n) if not params.batch_size else params.detach()
    keys = list(stacked.keys(True, True))
    shapes = [stacked[k].shape[1:] for k in keys]
    sizes = [s.numel() for s in shapes]
    if sum(sizes) > max_params:
        raise ValueError(f"max_curvature forms the full Hessian; these parameters have {sum(sizes)} entries "
                         f"(> max_params={max_params}). Use a smaller policy (e.g. policy=tabular) or raise "
                         "max_params.")
    flat = torch.cat([stacked[k].reshape(n, -1) for k in keys], dim=1)       # [n, P]
    out = []
    for i in range(n):
        def J_i(x: torch.Tensor, i: int = i) -> torch.Tensor:
            theta = stacked.clone()
            for k, chunk, shape in zip(keys, x.split(sizes), shapes):
                theta[k] = theta[k].index_put((torch.tensor([i]),), chunk.view(1, *shape))
            return oracle.expected_return(theta)[i]
        H = torch.autograd.functional.hessian(J_i, flat[i], vectorize=True)
        out.append(torch.linalg.eigvalsh(0.5 * (H + H.T))[-1])
    return torch.stack(out)
