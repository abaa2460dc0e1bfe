"""Value baselines of the policy-gradient estimator: the linear feature baseline and GAE on top of it.

The linear feature baseline of Duan et al. 2016 ("Benchmarking Deep Reinforcement Learning for Continuous
Control", rllab; the baseline of MAML's RL experiments and of pytorch-maml-rl, ``maml_rl/baseline.py``)
regresses the return-to-go on hand-made features of the state and the time step,

    V(s_h, h) = x(s_h, h)ᵀ β,     x(s, h) = [s, s², h/100, (h/100)², (h/100)³, 1]        (s flattened),

    β = argmin_β Σ_{valid rows} (x_hᵀ β - G_h)² + reg ‖β‖²,     G_h = Σ_{l≥h} γ^{l-h} r_l,

fitted per task on that task's batch of trajectories (ridge regression, reg = 1e-5 as in rllab).

**Leave one trajectory out.** rllab and pytorch-maml-rl fit β once, on all D trajectories, and subtract the
fitted values from the same trajectories. Trajectory j's baseline then depends on trajectory j's own actions
(through its returns in the fit), so E[∇log π(a_h|s_h) b^h] ≠ 0 and the estimator is slightly biased (by
O(1/D)). Here trajectory j's values come from the fit on the *other* D - 1 trajectories of its task,

    β_{-j} = (A_{-j} + reg I)⁻¹ c_{-j},     A_{-j} = Σ_{k≠j} X_kᵀ X_k,     c_{-j} = Σ_{k≠j} X_kᵀ y_k,

so V_j^h = x(s_h^j, h)ᵀ β_{-j} is a function of s_h^j (not of a_h^j or later) and of independent trajectories:
a baseline in the exact sense, and the estimator stays unbiased. The sums over k ≠ j are exclusive prefix plus
suffix sums of the per-trajectory Gram matrices (not the total minus trajectory j's own term), so not even the
rounding of A_{-j} depends on trajectory j. The fit runs in float64 (the cubic time features make XᵀX badly
conditioned for float32 at reg = 1e-5); A_{-j} + reg I is positive definite for any reg > 0, so the batched
solve always succeeds (rllab's retry with a larger reg is not needed).

**GAE** (Schulman et al. 2016, "High-Dimensional Continuous Control Using Generalized Advantage Estimation")
on these values: A_h = Σ_{l≥h} (γλ)^{l-h} δ_l, δ_l = r_l + γ V_{l+1} - V_l, with V = 0 after the last valid step
of each trajectory, whether it ended by termination, by a time limit (truncation) or at the end of the batch's
window H. That is exact, not an approximation: the estimator's objective counts the rewards up to the first
done only (``valid_mask``), so the value of what follows is 0 for that finite-horizon objective. With λ = 1 the
sum telescopes to A_h = G_h - V_h, the plain baseline; λ < 1 lowers the variance at the price of a bias
wherever V is not the true value.
"""

from __future__ import annotations

import torch
from torchrl.objectives.value.functional import generalized_advantage_estimate

__all__ = ["gae_advantages", "linear_baseline_features", "linear_feature_values", "returns_to_go"]


def returns_to_go(reward: torch.Tensor, gamma: float) -> torch.Tensor:
    """G_h = Σ_{l≥h} γ^{l-h} r_l along the last dim (discounted from step h, the regression target of V).

    Written as the backward recursion G_h = r_h + γ G_{h+1} (no division by γ^h, which underflows for long
    horizons). Rewards after a trajectory's first done must already be zero.

    >>> returns_to_go(torch.tensor([1.0, 1.0, 1.0]), 0.5)
    tensor([1.7500, 1.5000, 1.0000])
    """
    out = torch.empty_like(reward)
    acc = torch.zeros_like(reward[..., 0])
    for h in reversed(range(reward.shape[-1])):
        acc = reward[..., h] + gamma * acc
        out[..., h] = acc
    return out


def linear_baseline_features(observation: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """The features x(s_h, h) = [s, s², h/100, (h/100)², (h/100)³, 1] of every step, zero on invalid steps.

    Args:
        observation: ``[*T, D, H, *obs]`` states s_h (any trailing shape, flattened; any real or integer dtype).
        valid: ``[*T, D, H]`` bool, True on the steps that count (see ``valid_mask``); ``None``: all steps count,
            and ``observation`` must then have exactly one trailing feature dim.

    Returns:
        ``[*T, D, H, 2·O + 4]`` float64 features, O = the flattened observation size. Rows of invalid steps are
        all zero, so they add nothing to XᵀX and Xᵀy (as pytorch-maml-rl's masked features).
    """
    batch = observation.shape[:-1] if valid is None else valid.shape
    if len(batch) < 2 or observation.shape[:len(batch)] != batch:
        raise ValueError(f"observation {tuple(observation.shape)} must be laid out [*tasks, D, H, *obs] with the "
                         f"batch dims of valid {None if valid is None else tuple(valid.shape)}.")
    o = observation.reshape(*batch, -1)
    O, H = o.shape[-1], batch[-1]
    x = torch.empty(*batch, 2 * O + 4, dtype=torch.float64, device=o.device)
    x[..., :O] = o
    x[..., O:2 * O] = x[..., :O].square()
    t = torch.arange(H, dtype=torch.float64, device=o.device) / 100.0
    x[..., 2 * O] = t
    x[..., 2 * O + 1] = t * t
    x[..., 2 * O + 2] = t * t * t
    x[..., 2 * O + 3] = 1.0
    if valid is not None:   # masked_fill, not x * valid: junk (inf, nan) after a done stays out
        x.masked_fill_(~valid.unsqueeze(-1), 0.0)
    return x


def _exclusive_sum(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Σ_{k≠j} x_k along ``dim`` for every j, as a prefix sum over k < j plus a suffix sum over k > j."""
    zero = torch.zeros_like(x.narrow(dim, 0, 1))
    before = torch.cat([zero, x.narrow(dim, 0, x.shape[dim] - 1).cumsum(dim)], dim)
    rev = x.flip(dim)
    after = torch.cat([zero, rev.narrow(dim, 0, x.shape[dim] - 1).cumsum(dim)], dim).flip(dim)
    return before + after


def linear_feature_values(observation: torch.Tensor, returns: torch.Tensor, valid: torch.Tensor | None = None,
                          reg: float = 1e-5, in_sample: bool = False) -> torch.Tensor:
    """Leave-one-trajectory-out values V_j^h = x(s_h^j, h)ᵀ β_{-j} of the linear feature baseline.

    Args:
        observation: ``[*T, D, H, *obs]`` states s_h.
        returns: ``[*T, D, H]`` regression targets G_h = Σ_{l≥h} γ^{l-h} r_l (:func:`returns_to_go`).
        valid: ``[*T, D, H]`` bool, the steps that count; the fit uses only those, and V is 0 elsewhere.
        reg: the ridge coefficient (> 0; rllab's 1e-5).
        in_sample: fit β once on all D trajectories of the task and subtract its values from the same
            trajectories, as rllab and pytorch-maml-rl do (slightly biased, see the module docstring); the default
            fits each trajectory's β on the other D - 1.

    Returns:
        ``[*T, D, H]`` values in ``returns``' dtype, detached: trajectory j's come from the fit on the other
        D - 1 trajectories of its task (see the module docstring for why).
    """
    if returns.dim() < 2:
        raise ValueError(f"returns must be laid out [*tasks, D, H]; got shape {tuple(returns.shape)}.")
    D = returns.shape[-2]
    if D < 2 and not in_sample:
        raise ValueError("the linear baseline is fitted on the other trajectories of each task, so it needs at least "
                         f"2 trajectories per task (env.num_trajectories >= 2); got D={D}.")
    if not reg > 0:
        raise ValueError(f"reg must be > 0 (the ridge coefficient of the linear baseline); got {reg!r}.")
    if valid is None:
        valid = torch.ones(returns.shape, dtype=torch.bool, device=returns.device)
    if observation.shape[:returns.dim()] != returns.shape:
        raise ValueError(f"observation {tuple(observation.shape)} must start with the batch dims of the returns "
                         f"{tuple(returns.shape)} ([*tasks, D, H]).")
    with torch.no_grad():
        x = linear_baseline_features(observation, valid)                         # [*T, D, H, F]
        y = torch.where(valid, returns, 0).to(torch.float64)
        gram = torch.einsum("...hf,...hg->...fg", x, x)                           # [*T, D, F, F]
        xty = torch.einsum("...hf,...h->...f", x, y)                              # [*T, D, F]
        if in_sample:
            A, c = gram.sum(-3, keepdim=True), xty.sum(-2, keepdim=True)     # one β per task
        else:
            A, c = _exclusive_sum(gram, -3), _exclusive_sum(xty, -2)
        F = x.shape[-1]
        A = A + reg * torch.eye(F, dtype=A.dtype, device=A.device)
        beta = torch.linalg.solve(A, c.unsqueeze(-1)).squeeze(-1)               # [*T, D, F]: β_{-j}
        values = torch.einsum("...hf,...f->...h", x, beta)
    return values.to(returns.dtype)


def gae_advantages(reward: torch.Tensor, values: torch.Tensor, valid: torch.Tensor | None, gamma: float,
                   lam: float) -> torch.Tensor:
    """GAE(γ, λ) advantages A_h on the values V, with V = 0 after each trajectory's last valid step.

    Args:
        reward: ``[*T, D, H]`` rewards, zero on invalid steps.
        values: ``[*T, D, H]`` V(s_h, h), zero on invalid steps.
        valid: ``[*T, D, H]`` bool or ``None`` (all steps valid).
        gamma: γ.
        lam: λ ∈ [0, 1].

    Returns:
        ``[*T, D, H]`` A_h = Σ_{l≥h} (γλ)^{l-h} δ_l (G_h - V_h for λ = 1), zero on invalid steps.

    Uses ``torchrl.objectives.value.functional.generalized_advantage_estimate`` with the time dim last and a
    trailing feature dim of 1. Its ``terminated`` flag zeroes V_{h+1} and its ``done`` flag stops the recursion;
    both are set at the last valid step and after it (the window's last step included: a fixed horizon H is a
    finite-horizon problem, so V_H = 0 is exact, and so is V = 0 after a done, see the module docstring).
    """
    if valid is None:
        valid = torch.ones(reward.shape, dtype=torch.bool, device=reward.device)
    # step h ends its trajectory (V_{h+1} = 0, no propagation from h+1) iff step h+1 does not count (or h = H-1)
    next_valid = torch.cat([valid[..., 1:], torch.zeros_like(valid[..., :1])], -1)
    end = ~next_valid
    next_values = torch.cat([values[..., 1:], torch.zeros_like(values[..., :1])], -1) * next_valid.to(values.dtype)
    adv, _ = generalized_advantage_estimate(
        gamma, lam, values.unsqueeze(-1), next_values.unsqueeze(-1), reward.unsqueeze(-1),
        done=end.unsqueeze(-1), terminated=end.unsqueeze(-1), time_dim=-2,
    )
    return torch.where(valid, adv.squeeze(-1), 0)
