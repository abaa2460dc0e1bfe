"""The Gaussian MLP policy of MAML's continuous-control experiments, task-batched.

π(a|s; θ) = N(μ_θ(s), diag σ²) with a state-independent, learned log-std: the policy of Finn et al. 2017
(MAML, Section 5.3: a 2-layer 100-unit ReLU MLP there) as pytorch-maml-rl implements it (``NormalMLPPolicy``:
hidden layers 64×64 tanh on 2-D navigation, initial std 1.0, std floored at 1e-6), and ProMP's
``MetaGaussianMLPPolicy``. θ = (mean weights, log σ). The mean is a
:class:`~memrl_trl.modules.policy.PolicyNetwork` with ``action_dim`` outputs, so task-stacked parameters ``[B]``
run as one fused batched-GEMM chain (its ``frozen()`` fast path), and a stacked log σ ``[B, action_dim]`` gives
task i its own exploration noise.

The log-density of a stored action is what the policy-gradient estimator (eq. 8-9) differentiates:
log π(a|s; θ) = Σ_j log N(a_j; μ_j(s), σ_j²), summed over the action dims.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import nn
from torchrl.modules import ProbabilisticActor

from memrl_trl.modules.functional import make_actor
from memrl_trl.modules.policy import PolicyNetwork, _seeded

__all__ = ["GAUSSIAN_DISTRIBUTIONS", "INITS", "GaussianPolicyNetwork", "make_gaussian_policy"]

#: the action distributions of :func:`make_gaussian_policy`
GAUSSIAN_DISTRIBUTIONS = ("normal", "tanh_normal")
#: initialisations of the mean MLP: torch's ``nn.Linear`` default, or pytorch-maml-rl's ``NormalMLPPolicy`` init
INITS = ("default", "xavier")


class GaussianPolicyNetwork(nn.Module):
    """(loc, scale) of π(a|s; θ) = N(μ_θ(s), diag σ²): an MLP mean and a state-independent learned log σ.

    Accepts task-stacked parameters like :class:`~memrl_trl.modules.policy.PolicyNetwork`: with the mean's
    weights ``[B, out, in]`` and ``log_std`` ``[B, action_dim]``, observations ``[B, ...]`` of task i get task
    i's mean and σ.

    Args:
        obs_dim: observation size.
        action_dim: action size.
        obs_scale: observations are divided by this before the MLP (e.g. the arena's half-width).
        hidden: width of each hidden layer.
        depth: number of hidden layers.
        activation: ``tanh``, ``fast_tanh`` (:mod:`memrl_trl.modules.fast_tanh`), ``relu``, ``elu`` or ``silu``.
        init_std: initial σ in every action dim (log σ starts at ``log(init_std)``).
        min_std: σ is floored here (log σ clamped at ``log(min_std)``, as pytorch-maml-rl does) so that the
            log-density stays finite when the inner steps shrink σ; 0 disables the floor.
        init: ``"default"`` (torch's ``nn.Linear`` init, uniform in ±1/√fan_in for weights and biases) or
            ``"xavier"`` (pytorch-maml-rl's ``NormalMLPPolicy``: xavier-uniform weights, zero biases). On 2-D
            navigation the xavier init starts the mean at 0 for every state and adapts measurably better.
    """

    #: applies task-stacked parameters itself (``make_actor`` does not wrap it in ``TaskVmap``)
    task_batched = True

    def __init__(self, obs_dim: int, action_dim: int, obs_scale: float = 1.0, hidden: int = 64, depth: int = 2,
                 activation: str = "tanh", init_std: float = 1.0, min_std: float = 1e-6, init: str = "default"):
        super().__init__()
        if init not in INITS:
            raise ValueError(f"policy.init must be one of {list(INITS)}; got {init!r}.")
        if obs_dim < 1 or action_dim < 1 or obs_dim != int(obs_dim) or action_dim != int(action_dim):
            raise ValueError(f"policy.obs_dim and policy.action_dim must be integers >= 1; got obs_dim={obs_dim}, "
                             f"action_dim={action_dim}.")
        if not obs_scale > 0:
            raise ValueError(f"policy.obs_scale must be > 0; got {obs_scale}.")
        if not min_std >= 0:
            raise ValueError(f"policy.min_std must be >= 0; got {min_std}.")
        if not (init_std > 0 and init_std >= min_std and math.isfinite(init_std)):
            raise ValueError(f"policy.init_std must be finite, > 0 and >= min_std={min_std}; got {init_std}.")
        self.obs_dim, self.action_dim = int(obs_dim), int(action_dim)
        self.mean = PolicyNetwork(num_actions=self.action_dim, obs_scale=obs_scale, hidden=hidden, depth=depth,
                                  activation=activation, obs_dim=self.obs_dim)
        if init == "xavier":
            for linear in self.mean._linears:
                nn.init.xavier_uniform_(linear.weight)
                nn.init.zeros_(linear.bias)
        self.log_std = nn.Parameter(torch.full((self.action_dim,), math.log(init_std)))
        self.min_log_std = math.log(min_std) if min_std > 0 else None

    def _std(self) -> torch.Tensor:
        """σ = exp(max(log σ, log min_std)), ``[action_dim]`` or ``[B, action_dim]``."""
        log_std = self.log_std
        if self.min_log_std is not None:
            log_std = log_std.clamp_min(self.min_log_std)
        return log_std.exp()

    @staticmethod
    def _broadcast(std: torch.Tensor, loc: torch.Tensor) -> torch.Tensor:
        """σ expanded to ``loc``'s shape; a stacked σ ``[B, A]`` goes to rows ``[B, ..., A]`` of task i."""
        if std.dim() == 1:
            return std.expand_as(loc)
        if std.dim() != 2:
            raise ValueError(f"log_std has shape {tuple(std.shape)}: GaussianPolicyNetwork takes one task dim at "
                             "most ([action_dim] or [B, action_dim]); flatten the task dims of the parameters.")
        B = std.shape[0]
        if loc.dim() < 2 or loc.shape[0] != B:
            raise ValueError(f"task-stacked parameters have task dims {(B,)} but the input's leading dims are "
                             f"{tuple(loc.shape[:1])}; the input batch must start with the parameters' batch.")
        return std.view(B, *([1] * (loc.dim() - 2)), std.shape[-1]).expand_as(loc)

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.mean(observation)
        return loc, self._broadcast(self._std(), loc)

    def frozen(self) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
        """``forward`` with the parameters in place now bound once (a rollout calls it H times with one θ).

        Call it inside the ``to_module`` context that swaps θ in.
        """
        mean, std, broadcast = self.mean.frozen(), self._std(), self._broadcast

        def forward(observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            loc = mean(observation)
            return loc, broadcast(std, loc)

        return forward


def make_gaussian_policy(obs_dim: int = 2, action_dim: int = 2,
                         action_low: float | Sequence[float] | None = None,
                         action_high: float | Sequence[float] | None = None,
                         obs_scale: float = 1.0, hidden: int = 64, depth: int = 2, activation: str = "tanh",
                         init_std: float = 1.0, distribution: str = "normal", seed: int | None = None,
                         device: str | torch.device | None = None, min_std: float = 1e-6,
                         init: str = "default") -> ProbabilisticActor:
    """The Gaussian MLP policy (:class:`GaussianPolicyNetwork`) as a ``ProbabilisticActor``.

    The defaults are pytorch-maml-rl's 2-D navigation policy (Finn et al. 2017, Section 5.3): 64×64 tanh
    hidden layers, initial σ = 1. The actor reads ``"observation"``, writes ``"loc"``, ``"scale"`` and
    ``"action"``.

    Args:
        obs_dim, action_dim, obs_scale, hidden, depth, activation, init_std, min_std, init: see
            :class:`GaussianPolicyNetwork`.
        action_low, action_high: the action bounds, floats or one value per action dim. Required by
            ``"tanh_normal"``; ``"normal"`` does not use them.
        distribution: ``"normal"``: a ~ N(μ, σ²) unbounded, and the env clips it to its bounds; the stored
            ``"action"`` is the unclipped sample and the log-probs are of it (as in pytorch-maml-rl), which keeps
            eq. 8-9 an unbiased estimator of the clipped env's gradient. ``"tanh_normal"``: a =
            low + (high - low)·(tanh(u) + 1)/2 with u ~ N(μ, σ²) (``torchrl.modules.TanhNormal``), inside the
            bounds by construction, with the change-of-variables log-density.
        seed: if given, the initial weights are drawn from ``torch.manual_seed(seed)`` without disturbing the
            global generator's state afterwards.
        device: where the parameters live (the weights are drawn on the CPU first).

    Returns:
        a ``ProbabilisticActor`` whose ``get_dist(td).log_prob(action)`` sums over the action dims.

    >>> actor = make_gaussian_policy(obs_dim=2, action_dim=2, hidden=16, seed=0)
    >>> sorted(actor.out_keys)
    ['action', 'loc', 'scale']
    """
    if distribution not in GAUSSIAN_DISTRIBUTIONS:
        raise ValueError(f"policy.distribution must be one of {list(GAUSSIAN_DISTRIBUTIONS)} for the Gaussian "
                         f"policy; got {distribution!r}.")
    if distribution == "tanh_normal":
        if action_low is None or action_high is None:
            raise ValueError("distribution='tanh_normal' needs action_low and action_high (Hydra: "
                             "policy.action_low / policy.action_high, the env's action bounds); or use "
                             "distribution='normal' and let the env clip.")
        for name, bound in (("action_low", action_low), ("action_high", action_high)):
            n = torch.as_tensor(bound if isinstance(bound, float | int | torch.Tensor) else list(bound)).numel()
            if n not in (1, action_dim):
                raise ValueError(f"{name} must be a float or have action_dim={action_dim} values; got {bound}.")
    net = _seeded(seed, lambda: GaussianPolicyNetwork(obs_dim, action_dim, obs_scale, hidden, depth, activation,
                                                      init_std, min_std, init))
    return make_actor(net, distribution=distribution, action_low=action_low, action_high=action_high,
                      device=device)
