"""The paper's policy-gradient estimator (eq. 8-9) as a TorchRL ``LossModule``, for any task family.

For a trajectory τ = (s_0, a_0, r_0, ..., s_{H-1}, a_{H-1}, r_{H-1}) of task i,

    g_i(τ; θ) = Σ_{h<H} ∇ log π(a_h | s_h; θ) · R^h,     R^h = Σ_{l≥h} γ^l r_l        (eq. 8)

with γ^l counted from the start of the episode (not γ^{l-h}), and ∇J̃_i(D; θ) is the mean of g_i over the
trajectories of the batch D (eq. 9). It is an unbiased estimate of ∇J_i(θ) (tests compare it with the exact
DP gradient and with the analytic gradient of a Gaussian bandit). The loss returns ``-J̃`` as a surrogate
whose autograd gradient is exactly that estimate.

Batches are laid out ``[*T, D, H]``: any leading task dims ``*T``, then trajectories, then time (TorchRL's
rollouts and collectors put time last). Per-task quantities keep the ``[*T]`` shape; the loss sums over tasks
so that one backward pass gives every task's gradient in its own slice of task-stacked parameters.

**Episodes shorter than the window.** Collectors reset a sub-env after a done and keep stepping a new episode
inside the same H steps. Only the steps up to and including each trajectory's first done count
(:func:`valid_mask`, read from ``("next", "done")``): later rewards are dropped from every R^h and from the
returns, later log-probs contribute nothing. Without a done key (or with the only done at the last step, as on
the grid) every step counts and the numbers are those of the unmasked formulas, bit for bit.

**Actions with several dimensions.** Log-probs (and entropies) that a distribution returns per action
dimension (``torch.distributions.Normal``: ``[*T, D, H, A]``) are summed over the dims beyond the batch's, so
a factorised Gaussian gives the same loss with ``Normal`` as with ``torchrl.modules.IndependentNormal``.

**Baselines** (``baseline``), all of which keep the estimator unbiased: the per-step weight R^h becomes
R^h - b^h with

* ``"none"``: b = 0 (the paper);
* ``"leave_one_out"``: b^h_j = mean of R^h over the other D - 1 trajectories of the task;
* ``"linear"``: b^h_j = γ^h V_j(s_h, h), the linear feature baseline of Duan et al. 2016 (rllab; MAML's and
  pytorch-maml-rl's), a ridge fit of the return-to-go G_h = Σ_{l≥h} γ^{l-h} r_l on [s, s², h/100, (h/100)²,
  (h/100)³, 1], fitted per task on the *other* D - 1 trajectories (unbiased; pytorch-maml-rl fits in-sample,
  which is slightly biased): :mod:`memrl_trl.objectives.baselines`. The weight is γ^h (G_h - V_h), i.e. the
  paper's γ^h from the episode start is kept.

With ``baseline="linear"`` and ``gae_lambda`` λ < 1 the weight is γ^h A_h with A the GAE(γ, λ) advantages on V
(Schulman et al. 2016): lower variance, biased unless V is exact. λ = 1 is the plain linear baseline.

The per-step weights, masks, returns and the surrogate are plain tensor functions in
:mod:`memrl_trl.objectives.weights` (re-exported here); this module holds the ``LossModule`` that applies them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, TensorDictModule
from tensordict.utils import NestedKey
from torch.distributions import Distribution
from torchrl.objectives import LossModule

from memrl_trl.objectives.weights import (  # noqa: F401  (re-exported: this module's API before the split)
    BASELINE_FITS,
    BASELINES,
    WEIGHTS,
    _check_gae,
    _check_weights,
    advantage_normalization,
    baseline_values,
    discounted_reward_to_go,
    masked_rewards,
    policy_gradient_surrogate,
    policy_gradient_weights,
    sampled_return,
    valid_mask,
)

__all__ = ["BASELINES", "BASELINE_FITS", "WEIGHTS", "PolicyGradientLoss", "advantage_normalization", "baseline_values",
           "discounted_reward_to_go", "distribution_class", "exact_objective", "masked_rewards",
           "policy_gradient_surrogate", "policy_gradient_weights", "sampled_return", "valid_mask"]


def _sum_event_dims(x: torch.Tensor, batch_dims: int) -> torch.Tensor:
    """Sum the per-action-dimension terms of a log-prob or entropy (dims beyond the batch's)."""
    return x.sum(tuple(range(batch_dims, x.dim()))) if x.dim() > batch_dims else x


def distribution_class(actor) -> type | None:
    """The distribution class of a ``ProbabilisticActor`` (its last probabilistic module), or ``None``."""
    found = None
    for module in actor.modules():
        if isinstance(module, ProbabilisticTensorDictModule):
            found = module
    cls = getattr(found if found is not None else actor, "distribution_class", None)
    return cls if isinstance(cls, type) else None


def _entropy_kind(cls: type | None) -> str | None:
    """``"analytic"``, ``"sampled"`` (no entropy(), a reparameterised rsample()), ``"none"``, or ``None`` (unknown)."""
    if cls is None or not issubclass(cls, Distribution):
        return None
    if cls.entropy is not Distribution.entropy:
        return "analytic"
    has_rsample = getattr(cls, "has_rsample", False)
    # TransformedDistribution / Independent make has_rsample a property of the base: trust an own rsample()
    if has_rsample is True or (isinstance(has_rsample, property) and cls.rsample is not Distribution.rsample):
        return "sampled"
    return "none"


def exact_objective(J: torch.Tensor) -> TensorDict:
    """:class:`PolicyGradientLoss`'s output for the exact per-task returns J_i ``[*T]``: ``loss_objective`` =
    -Σ_i J_i (differentiable), ``objective`` and ``return`` (J_i, detached) and ``return_mean``."""
    return TensorDict(
        loss_objective=-J.sum(),
        objective=J.detach(),
        **{"return": J.detach()},
        return_mean=J.detach().mean(),
    )


class PolicyGradientLoss(LossModule):
    """``-J̃_i`` summed over tasks, from a ``[*T, D, H]`` batch of trajectories (eq. 8-9).

    Args:
        actor_network: the policy (a ``ProbabilisticActor``); its parameters are the default θ.
        gamma: discount γ.
        baseline: ``"none"`` (the paper), ``"leave_one_out"`` or ``"linear"`` (see the module docstring); the
            last two need D ≥ 2 trajectories per task, ``"linear"`` also the observations.
        entropy_coeff: c ≥ 0, weight of the optional entropy bonus (0: the paper's estimator alone).
        gae_lambda: λ ∈ [0, 1] of GAE on the linear baseline's values; 1 (the default) is the plain baseline, and
            λ < 1 needs ``baseline="linear"``.
        normalize_advantages: standardise the per-step weights per task and average them over each episode's
            steps, as pytorch-maml-rl's loss does (:func:`advantage_normalization`); off by default (the paper's
            estimator). It makes step sizes independent of the rewards' units.
        weights: ``"discounted"`` (the paper's eq. 8: R^h with γ^l counted from the episode start) or
            ``"advantage"`` (pytorch-maml-rl: returns-to-go G_h discounted from step h, minus the baseline, no
            γ^h factor); see :func:`policy_gradient_weights`.
        baseline_fit: how the linear baseline is fitted: ``"leave_one_out"`` (each trajectory's values from the
            fit on the task's other trajectories; unbiased) or ``"in_sample"`` (one fit on the whole batch,
            subtracted from the same trajectories, as rllab and pytorch-maml-rl).

    :class:`~memrl_trl.objectives.Estimator` holds these settings as one component
    (``estimator.loss(actor)`` builds this loss).

    Every per-step quantity counts only the steps up to and including each trajectory's first done
    (``("next", "done")``; all steps when absent). Multi-dimensional log-probs and entropies are summed over
    the action dims.

    With ``entropy_coeff`` c > 0 it also returns ``loss_entropy`` = -c Σ_i mean_D Σ_h H(π(·|s_h; θ_i)), an
    entropy bonus on the sampled states (not part of the paper's eq. 8-9; 0, the default, leaves it out), and
    ``entropy`` (per task, mean nats per valid step). H is the distribution's analytic ``entropy()`` where it
    has one (categorical, Normal, IndependentNormal); otherwise (TorchRL's ``TanhNormal``) the one-sample
    estimate -log π(ã|s_h) with ã = ``rsample()``, reparameterised, so its value is an unbiased estimate of H
    and its gradient an unbiased estimate of ∇H (the score term -∇_θ log π(a) has mean 0, the pathwise term
    through ã is the rest). It draws random numbers (one ``rsample`` per forward). A distribution with neither
    is refused when the loss is built.

    Forward returns ``loss_objective`` (the scalar to minimise) and detached diagnostics: ``objective``
    (per-task surrogate values), ``return`` (per-task sampled discounted return, mean over D) and
    ``return_mean``. ``forward(td, params=theta)`` evaluates task-stacked parameters ``theta`` ``[*T]``.
    :meth:`exact` gives the same output from the exact J_i instead of a batch, so the loss is an objective of
    the objective-source protocol (:mod:`memrl_trl.adaptation.source`).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read from the trajectory batch; change them with ``set_keys``.

        Attributes:
            action: the taken actions. Defaults to ``"action"``.
            reward: the reward, read under ``"next"``. Defaults to ``"reward"``.
            done: the done flag, read under ``"next"`` (optional: all steps count without it). Defaults to
                ``"done"``.
            observation: the state s_h the linear baseline regresses on (only read with
                ``baseline="linear"``). Defaults to ``"observation"``.
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        observation: NestedKey = "observation"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    actor_network: TensorDictModule
    actor_network_params: TensorDictBase
    target_actor_network_params: TensorDictBase

    def __init__(self, actor_network: TensorDictModule, gamma: float = 0.99, baseline: str = "none",
                 entropy_coeff: float = 0.0, gae_lambda: float = 1.0, normalize_advantages: bool = False,
                 weights: str = "discounted", baseline_fit: str = "leave_one_out"):
        super().__init__()
        _check_weights(weights)
        if baseline_fit not in BASELINE_FITS:
            raise ValueError(f"baseline_fit (Hydra: estimator.baseline_fit) must be one of {BASELINE_FITS}; "
                             f"got {baseline_fit!r}.")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1]; got {gamma}.")
        if baseline not in BASELINES:
            raise ValueError(f"baseline must be one of {BASELINES}; got {baseline!r}.")
        if not entropy_coeff >= 0:
            raise ValueError(f"entropy_coeff (Hydra: estimator.entropy_coeff) must be >= 0; got {entropy_coeff!r}.")
        _check_gae(baseline, gae_lambda)
        self._entropy_kind = _entropy_kind(distribution_class(actor_network))
        if entropy_coeff and self._entropy_kind == "none":
            cls = distribution_class(actor_network)
            raise ValueError(
                f"entropy_coeff > 0 (Hydra: estimator.entropy_coeff) needs a policy distribution with an analytic "
                f"entropy() or a reparameterised rsample() (for a sampled estimate); {cls.__name__} has neither. "
                f"Set estimator.entropy_coeff=0 or use such a distribution."
            )
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.gamma, self.baseline, self.entropy_coeff = float(gamma), baseline, float(entropy_coeff)
        self.gae_lambda, self.normalize_advantages = float(gae_lambda), bool(normalize_advantages)
        self.weights, self.baseline_fit = weights, baseline_fit
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        keys = [self.tensor_keys.action, ("next", self.tensor_keys.reward), ("next", self.tensor_keys.done),
                *self.actor_network.in_keys]
        if self.baseline == "linear":
            keys.append(self.tensor_keys.observation)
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
        """log π(a_h|s_h; θ) of the stored actions, ``[*T, D, H]`` (differentiable in ``params``; per-dimension
        log-probs summed over the action dims)."""
        return self._log_prob(self.dist(tensordict, params), tensordict)

    def _log_prob(self, dist, tensordict: TensorDictBase) -> torch.Tensor:
        return _sum_event_dims(dist.log_prob(tensordict.get(self.tensor_keys.action)), tensordict.batch_dims)

    def entropy(self, dist, tensordict: TensorDictBase) -> torch.Tensor:
        """H(π(·|s_h)) ``[*T, D, H]``: analytic, or -log π(ã|s_h) with ã = ``dist.rsample()`` (see the class doc)."""
        ent = None
        if self._entropy_kind != "sampled":
            try:
                ent = dist.entropy()
            except NotImplementedError:
                ent = None
        if ent is None:
            if not dist.has_rsample:
                raise ValueError(f"entropy_coeff > 0 (Hydra: estimator.entropy_coeff) needs a policy distribution "
                                 f"with an analytic entropy() or a reparameterised rsample(); "
                                 f"{type(dist).__name__} has neither. Set estimator.entropy_coeff=0 or use such a "
                                 f"distribution.")
            ent = -dist.log_prob(dist.rsample())
        return _sum_event_dims(ent, tensordict.batch_dims)

    def rewards(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(rewards ``[*T, D, H]`` zeroed after each first done, the valid mask or ``None``): :func:`masked_rewards`."""
        key = ("next", self.tensor_keys.reward)
        if key not in tensordict.keys(True):
            raise KeyError(f"reward key {key} not found in the batch; set it with loss.set_keys(reward=...).")
        return masked_rewards(tensordict, key, ("next", self.tensor_keys.done))

    def observation(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """The states the linear baseline regresses on (``None`` unless ``baseline="linear"``)."""
        if self.baseline != "linear":
            return None
        key = self.tensor_keys.observation
        if key not in tensordict.keys(True):
            raise KeyError(f"observation key {key!r} (read by the linear baseline) not found in the batch; set it with "
                           f"loss.set_keys(observation=...).")
        return tensordict.get(key)

    def exact(self, J: torch.Tensor, params: TensorDictBase | None = None) -> TensorDictBase:
        """The output of :meth:`forward` with the exact J_i(θ_i) ``[*T]`` in place of the sampled surrogate:
        ``loss_objective`` = -Σ_i J_i (its gradient is the exact -∇J_i in slice i of θ), ``objective`` and
        ``return`` (both J_i, detached) and ``return_mean`` (:func:`exact_objective`).

        ``params`` is unused: J already depends on it. The entropy bonus is measured on sampled states and has no
        exact counterpart here, so a loss with ``entropy_coeff`` > 0 refuses."""
        if self.entropy_coeff:
            raise ValueError("estimator.entropy_coeff is a bonus on sampled states and has no exact counterpart here; "
                             "set estimator.entropy_coeff=0 with exact=true.")
        return exact_objective(J)

    def weights_of(self, tensordict: TensorDictBase, reward: torch.Tensor, valid: torch.Tensor | None,
                   reward_to_go: torch.Tensor | None = None) -> torch.Tensor:
        """The estimator's per-step weights ψ_h ``[*T, D, H]`` of a batch (detached; zero on invalid steps):
        :func:`policy_gradient_weights` with this loss's settings, normalised when ``normalize_advantages``."""
        w = policy_gradient_weights(reward, self.gamma, self.baseline, valid=valid,
                                    observation=self.observation(tensordict), gae_lambda=self.gae_lambda,
                                    reward_to_go=reward_to_go if self.weights == "discounted" else None,
                                    weights=self.weights, in_sample=self.baseline_fit == "in_sample")
        if self.normalize_advantages:
            m, c = advantage_normalization(w, valid)
            w = (w - m) * c
            if valid is not None:
                w = torch.where(valid, w, 0)
        return w

    def forward(self, tensordict: TensorDictBase, params: TensorDictBase | None = None) -> TensorDictBase:
        if tensordict.ndim < 2:
            raise ValueError(
                f"PolicyGradientLoss expects trajectories laid out [*tasks, D, H] (time last); got batch "
                f"{tuple(tensordict.batch_size)}. Pass whole episodes from a collector or env.rollout."
            )
        reward, valid = self.rewards(tensordict)                # [*T, D, H], zero after each first done
        R = discounted_reward_to_go(reward, self.gamma)
        weights = self.weights_of(tensordict, reward, valid, R)
        dist = self.dist(tensordict, params)
        surrogate = policy_gradient_surrogate(self._log_prob(dist, tensordict), weights, "none", valid)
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
            ent = self.entropy(dist, tensordict)                         # [*T, D, H]
            if valid is not None:
                ent = torch.where(valid, ent, 0)
            out.set("loss_entropy", -self.entropy_coeff * ent.sum(-1).mean(-1).sum())
            per_step = ent.mean((-2, -1))
            if valid is not None:   # mean over valid steps: × (D·H / #valid), exactly 1 when all steps count
                per_step = per_step * (valid.shape[-2] * valid.shape[-1] / valid.sum((-2, -1)))
            out.set("entropy", per_step.detach())                        # per task, nats per step
        return out
