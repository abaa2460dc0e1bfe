"""The paper's policy-gradient estimator (eq. 8-9) as a TorchRL ``LossModule``.

For a trajectory τ = (s_0, a_0, r_0, ..., s_{H-1}, a_{H-1}, r_{H-1}) of task i,

    g_i(τ; θ) = Σ_{h<H} ∇ log π(a_h | s_h; θ) · R^h,     R^h = Σ_{l≥h} γ^l r_l        (eq. 8)

with γ^l counted from the start of the episode (not γ^{l-h}), and ∇J̃_i(D; θ) is the mean of g_i over the
trajectories of the batch D (eq. 9). It is an unbiased estimate of ∇J_i(θ) (tests compare it with the exact
DP gradient). The loss returns ``-J̃`` as a surrogate whose autograd gradient is exactly that estimate.

Batches are laid out ``[*T, D, H]``: any leading task dims ``*T``, then trajectories, then time (TorchRL's
rollouts and collectors put time last). Per-task quantities keep the ``[*T]`` shape; the loss sums over tasks
so that one backward pass gives every task's gradient in its own slice of task-stacked parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

__all__ = ["BASELINES", "PolicyGradientLoss", "discounted_reward_to_go", "policy_gradient_surrogate",
           "sampled_return"]

BASELINES = ("none", "leave_one_out")


def discounted_reward_to_go(reward: torch.Tensor, gamma: float) -> torch.Tensor:
    """R^h = Σ_{l≥h} γ^l r_l along the last dim (eq. 8; γ^l from the episode start).

    >>> discounted_reward_to_go(torch.tensor([1.0, 1.0, 1.0]), 0.5)
    tensor([1.7500, 0.7500, 0.2500])
    """
    H = reward.shape[-1]
    disc = gamma ** torch.arange(H, dtype=reward.dtype, device=reward.device)
    return (disc * reward).flip(-1).cumsum(-1).flip(-1)


def sampled_return(batch: TensorDictBase, gamma: float, reward_key: NestedKey = ("next", "reward")) -> torch.Tensor:
    """Per-task discounted return Σ_h γ^h r_h, averaged over the D trajectories of a ``[*T, D, H]`` batch."""
    reward = batch.get(reward_key).reshape(batch.batch_size)
    return discounted_reward_to_go(reward, gamma)[..., 0].mean(-1)


def policy_gradient_surrogate(log_prob: torch.Tensor, reward_to_go: torch.Tensor,
                              baseline: str = "none") -> torch.Tensor:
    """Per-task surrogate whose gradient is ∇J̃ (eq. 9): mean over D of Σ_h log π(a_h|s_h) (R^h - b^h).

    Args:
        log_prob: ``[*T, D, H]`` log π(a_h|s_h; θ), differentiable.
        reward_to_go: ``[*T, D, H]`` R^h (treated as a constant).
        baseline: ``"none"`` (the paper) or ``"leave_one_out"``: b^h_j is the mean of R^h over the other
            D-1 trajectories of the same task, which leaves the estimate unbiased and lowers its variance.

    Returns:
        ``[*T]`` surrogate values.
    """
    R = reward_to_go.detach()
    if baseline == "leave_one_out":
        D = R.shape[-2]
        if D < 2:
            raise ValueError("the leave_one_out baseline needs at least 2 trajectories per task "
                             "(env.num_trajectories >= 2).")
        R = R - (R.sum(-2, keepdim=True) - R) / (D - 1)
    elif baseline != "none":
        raise ValueError(f"baseline must be one of {BASELINES}; got {baseline!r}.")
    return (log_prob * R).sum(-1).mean(-1)


class PolicyGradientLoss(LossModule):
    """``-J̃_i`` summed over tasks, from a ``[*T, D, H]`` batch of trajectories (eq. 8-9).

    Args:
        actor_network: the policy (a ``ProbabilisticActor``); its parameters are the default θ.
        gamma: discount γ.
        baseline: see :func:`policy_gradient_surrogate`.
        entropy_coeff: c ≥ 0, weight of the optional entropy bonus (0: the paper's estimator alone).

    With ``entropy_coeff`` c > 0 it also returns ``loss_entropy`` = -c Σ_i mean_D Σ_h H(π(·|s_h; θ_i)), an
    entropy bonus on the sampled states (not part of the paper's eq. 8-9; 0, the default, leaves it out), and
    ``entropy`` (per task, mean nats per step).

    Forward returns ``loss_objective`` (the scalar to minimise) and detached diagnostics: ``objective``
    (per-task surrogate values), ``return`` (per-task sampled discounted return, mean over D) and
    ``return_mean``. ``forward(td, params=theta)`` evaluates task-stacked parameters ``theta`` ``[*T]``.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read from the trajectory batch; change them with ``set_keys``.

        Attributes:
            action: the taken action indices. Defaults to ``"action"``.
            reward: the reward, read under ``"next"``. Defaults to ``"reward"``.
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    actor_network: TensorDictModule
    actor_network_params: TensorDictBase
    target_actor_network_params: TensorDictBase

    def __init__(self, actor_network: TensorDictModule, gamma: float = 0.99, baseline: str = "none",
                 entropy_coeff: float = 0.0):
        super().__init__()
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1]; got {gamma}.")
        if baseline not in BASELINES:
            raise ValueError(f"baseline must be one of {BASELINES}; got {baseline!r}.")
        if not entropy_coeff >= 0:
            raise ValueError(f"entropy_coeff (Hydra: algo.entropy_coeff) must be >= 0; got {entropy_coeff!r}.")
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.gamma, self.baseline, self.entropy_coeff = float(gamma), baseline, float(entropy_coeff)
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        keys = [self.tensor_keys.action, ("next", self.tensor_keys.reward), *self.actor_network.in_keys]
        self.in_keys = list(dict.fromkeys(keys))
        self.out_keys = ["loss_objective", "objective", "return", "return_mean"]
        if self.entropy_coeff:
            self.out_keys += ["loss_entropy", "entropy"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    def dist(self, tensordict: TensorDictBase, params: TensorDictBase | None = None):
        """π(·|s_h; θ) at the stored states, batch ``[*T, D, H]`` (differentiable in ``params``)."""
        params = self.actor_network_params if params is None else params
        with params.to_module(self.actor_network, preserve_module_state=False):
            return self.actor_network.get_dist(tensordict)

    def log_prob(self, tensordict: TensorDictBase, params: TensorDictBase | None = None) -> torch.Tensor:
        """log π(a_h|s_h; θ) of the stored actions, ``[*T, D, H]`` (differentiable in ``params``)."""
        return self.dist(tensordict, params).log_prob(tensordict.get(self.tensor_keys.action))

    def forward(self, tensordict: TensorDictBase, params: TensorDictBase | None = None) -> TensorDictBase:
        if tensordict.ndim < 2:
            raise ValueError(
                f"PolicyGradientLoss expects trajectories laid out [*tasks, D, H] (time last); got batch "
                f"{tuple(tensordict.batch_size)}. Pass whole episodes from a collector or env.rollout."
            )
        key = ("next", self.tensor_keys.reward)
        if key not in tensordict.keys(True):
            raise KeyError(f"reward key {key} not found in the batch; set it with loss.set_keys(reward=...).")
        reward = tensordict.get(key)
        reward = reward.reshape(tensordict.batch_size)      # [*T, D, H, 1] -> [*T, D, H]
        R = discounted_reward_to_go(reward, self.gamma)
        dist = self.dist(tensordict, params)
        surrogate = policy_gradient_surrogate(dist.log_prob(tensordict.get(self.tensor_keys.action)), R,
                                              self.baseline)
        ret = R[..., 0].mean(-1).detach()
        out = TensorDict(
            loss_objective=-surrogate.sum(),
            objective=surrogate.detach(),
            **{"return": ret},
            return_mean=ret.mean(),
        )
        if self.entropy_coeff:
            # Entropy bonus c·Ĥ_i, Ĥ_i = mean over D of Σ_h H(π(·|s_h; θ_i)) at the sampled states: it keeps
            # actions that the estimator's signal has not reached yet (e.g. pausing on a goal) from dying out.
            ent = dist.entropy()                                         # [*T, D, H]
            out.set("loss_entropy", -self.entropy_coeff * ent.sum(-1).mean(-1).sum())
            out.set("entropy", ent.mean((-2, -1)).detach())              # per task, nats per step
        return out
