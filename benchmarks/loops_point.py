"""A pure-torch reference of one MEMRL meta-iteration on MAML's 2-D point navigation, for ``benchmarks/point_nav.py``.

:class:`PureTorchPointMEMRL` runs exactly the project's algorithm (Algorithm 1 with the paper's estimator, eq. 8-9,
and plain proximal ascent) for all B tasks at once, as a minimal loop on plain tensors: no TorchRL, no
TensorDict, no env or module classes. For every task i, K inner steps θ ← θ + β[∇J̃_i(D^k; θ) - λ(θ - w)] from
θ⁰ = w, each on a fresh batch D^k of D trajectories of H steps drawn from π(·; θ), then
w ← w + α·mean_i λ(θ̃_i - w).

* Policy: the Gaussian MLP of :func:`~memrl_trl.modules.make_gaussian_policy` (inputs divided by ``obs_scale``,
  tanh hidden layers as batched GEMMs ``baddbmm`` with task-stacked weights ``[B, out, in]``, a linear output
  layer giving the mean, and a state-independent log σ ``[B, 2]`` floored at ``log(min_std)``).
* Sampling: a_h = ``torch.normal(μ(s_h), σ)`` once per step, the draw ``torchrl.modules.IndependentNormal``'s
  ``sample()`` makes, so the random numbers are the project's direct sampler's, in the same order.
* Env: s_0 = 0, s' = s + clip(a, ±max_action), r = -‖s' - g‖₂ (the stored action is the unclipped sample).
* Estimator (eq. 8-9): surrogate mean_D Σ_h log π(a_h|s_h; θ) R^h, R^h = Σ_{l≥h} γ^l r_l (γ^l from the
  episode start), log π summed over the 2 action dims; gradients by ``torch.autograd.grad``.

It computes the same floating-point operations as the project's pipeline with the direct sampler, so from the
same seed and tasks it reaches the same w (``tests/benchmarks/test_point_nav.py``).

Two variants measure what the pipeline could gain (``benchmarks/point_nav.py``'s ``pure-torch variants`` rows; the
pipeline does neither):

* ``reuse_rollout_mean=True``: the rollout records the graph of each step's μ_θ(s_h), and the estimator uses those
  means instead of a second forward pass over all H·B·D states (one backward through H small graphs instead of one
  large one). The same numbers as the default where the per-step and the batched GEMMs round alike.
* ``activation="sigmoid"``: the hidden activation as 2σ(2x) - 1, which equals tanh x up to rounding (within about
  2 float32 ulps of 1 in absolute error), computed by a faster kernel than ``torch.tanh`` on some CPUs. Its floats
  differ from tanh's, so its w differs from the project's in the last digits.

Parameters are lists ``[W1, b1, W2, b2, W3, b3, log_std]`` (weights ``[out, in]``, or ``[B, out, in]`` per task;
:func:`point_policy_params`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from benchmarks.loops import _discounted_reward_to_go

__all__ = ["PureTorchPointMEMRL", "load_point_policy_params", "point_policy_params"]

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


def _policy_tensors(actor) -> list[torch.Tensor]:
    """The actor's own parameters in :func:`point_policy_params` order (no copies)."""
    net = actor.module[0].module
    return [t for layer in net.mean._linears for t in (layer.weight, layer.bias)] + [net.log_std]


def point_policy_params(actor) -> list[torch.Tensor]:
    """Weights and biases of a :func:`~memrl_trl.modules.make_gaussian_policy` actor's mean, then its log σ (copies)."""
    return [t.detach().clone() for t in _policy_tensors(actor)]


def load_point_policy_params(actor, params: Sequence[torch.Tensor]) -> None:
    """Write :func:`point_policy_params`-ordered tensors back into the actor."""
    with torch.no_grad():
        for p, v in zip(_policy_tensors(actor), params):
            p.copy_(v)


class PureTorchPointMEMRL:
    """MEMRL on 2-D point navigation on plain tensors, all tasks at once.

    Args:
        w: meta-parameters (:func:`point_policy_params` order, unstacked); updated in place by :meth:`step`.
        goals: ``[B, 2]`` goals, one per task.
        D, H, K: trajectories per task, horizon, inner steps.
        beta, lam, alpha, gamma: β, λ, α, γ of Algorithm 1.
        max_action: actions are clipped to ``[-max_action, max_action]²`` by the env.
        obs_scale: observations are divided by this before the MLP.
        min_std: σ floor (log σ clamped at ``log(min_std)``); 0 disables it.
    """

    def __init__(self, w: Sequence[torch.Tensor], goals: torch.Tensor, D: int, H: int = 100, K: int = 2,
                 beta: float = 0.05, lam: float = 1.0, alpha: float = 0.5, gamma: float = 0.99,
                 max_action: float = 0.1, obs_scale: float = 1.0, min_std: float = 1e-6,
                 reuse_rollout_mean: bool = False, activation: str = "tanh"):
        if activation not in ("tanh", "sigmoid"):
            raise ValueError(f"activation must be 'tanh' or 'sigmoid' (2σ(2x) - 1); got {activation!r}")
        self.w = [p.detach().clone() for p in w]
        self.goals = goals.float()
        self.B, self.D, self.H, self.K = goals.shape[0], D, H, K
        self.beta, self.lam, self.alpha, self.gamma = beta, lam, alpha, gamma
        self.max_action, self.obs_scale = float(max_action), float(obs_scale)
        self.min_log_std = math.log(min_std) if min_std > 0 else None
        self.reuse_rollout_mean, self.activation = reuse_rollout_mean, activation

    def std(self, theta: Sequence[torch.Tensor]) -> torch.Tensor:
        """σ ``[B, 2]`` = exp(max(log σ, log min_std))."""
        log_std = theta[-1]
        if self.min_log_std is not None:
            log_std = log_std.clamp_min(self.min_log_std)
        return log_std.exp()

    def mean(self, theta: Sequence[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        """μ_θ(obs) for ``obs`` ``[B, ..., 2]``: one batched GEMM per layer with task-stacked weights."""
        x = obs / self.obs_scale
        h = x.reshape(self.B, -1, x.shape[-1])
        n = (len(theta) - 1) // 2
        for j in range(n):
            h = torch.baddbmm(theta[2 * j + 1].unsqueeze(1), h, theta[2 * j].transpose(1, 2))
            if j < n - 1:
                h = torch.tanh(h) if self.activation == "tanh" else torch.sigmoid(2 * h).mul(2).sub(1)
        return h.view(*x.shape[:-1], h.shape[-1])

    def rollout(self, theta: Sequence[torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """One episode per (task, trajectory): observations ``[B, D, H, 2]``, actions ``[B, D, H, 2]``, rewards,
        and with ``reuse_rollout_mean`` the means μ_θ(s_h) ``[B, D, H, 2]`` with their graph (else ``None``)."""
        B, D = self.B, self.D
        obs = torch.zeros(B, D, 2, device=self.goals.device)
        goal = self.goals.unsqueeze(1)
        with torch.no_grad():
            std = self.std(theta).view(B, 1, -1)
        all_obs, all_act, all_rew, all_loc = [], [], [], []
        for _ in range(self.H):
            with torch.set_grad_enabled(self.reuse_rollout_mean):
                loc = self.mean(theta, obs)
            with torch.no_grad():
                a = torch.normal(loc.detach(), std.expand_as(loc))     # IndependentNormal.sample()'s draw
                nxt = obs + a.clamp(-self.max_action, self.max_action)
                all_obs.append(obs)
                all_act.append(a)
                all_loc.append(loc)
                all_rew.append(-torch.linalg.vector_norm(nxt - goal, dim=-1))
            obs = nxt
        locs = torch.stack(all_loc, 2) if self.reuse_rollout_mean else None
        return torch.stack(all_obs, 2), torch.stack(all_act, 2), torch.stack(all_rew, 2), locs

    def log_prob(self, theta: Sequence[torch.Tensor], obs: torch.Tensor, act: torch.Tensor,
                 loc: torch.Tensor | None = None) -> torch.Tensor:
        """log π(a|s; θ) ``[B, D, H]``, the Normal log-density summed over the action dims (``loc``: the rollout's
        μ_θ(s), else computed here)."""
        loc = self.mean(theta, obs) if loc is None else loc
        scale = self.std(theta).view(self.B, *([1] * (loc.dim() - 2)), -1).expand_as(loc)
        return (-((act - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI).sum(-1)

    def inner_step(self, theta: list[torch.Tensor], w: list[torch.Tensor], obs, act, rew, loc=None) -> None:
        """θ ← θ + β[∇J̃(D; θ) - λ(θ - w)] for every task at once, in place (one backward pass)."""
        returns = _discounted_reward_to_go(rew, self.gamma)
        surrogate = (self.log_prob(theta, obs, act, loc) * returns).sum(-1).mean(-1)
        grads = torch.autograd.grad(-surrogate.sum(), theta)                    # -∇J̃_i in task i's slice
        with torch.no_grad():
            for t, p, g in zip(theta, w, grads):
                # ∇(λ/2‖θ - w‖²) = λ(θ - w), added to the estimator's gradient: the step on -F̃_i
                t.add_(g + (t - p) * self.lam, alpha=-self.beta)

    def step(self) -> list[torch.Tensor]:
        """One meta-iteration; returns θ̃ ``[B, ...]`` and updates ``self.w`` in place."""
        w = [p.expand(self.B, *p.shape) for p in self.w]
        theta = [p.clone().requires_grad_(True) for p in w]
        for _ in range(self.K):
            self.inner_step(theta, w, *self.rollout(theta))
        with torch.no_grad():
            for p, t in zip(self.w, theta):
                # the mean over tasks as the project takes it: a float64 sum, one division, one rounding
                p.add_(((t - p) * self.lam).double().sum(0).div(self.B).to(p.dtype), alpha=self.alpha)
        return [t.detach() for t in theta]
