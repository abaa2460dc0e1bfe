"""The per-step weights of the estimator (eq. 8) and what they are built from: the valid steps of each episode,
the returns-to-go, the baselines b^h, GAE, the per-task normalisation, and the surrogate Σ_h log π · weight.

:class:`~memrl_trl.objectives.PolicyGradientLoss` (:mod:`memrl_trl.objectives.policy_gradient`, whose docstring
gives the formulas and the baselines) combines them with the policy's log-probabilities; they are plain tensor
functions of ``[*T, D, H]`` rewards and masks, so the meta-algorithms (MAML's DiCE objective, MAML-TRPO's
surrogate) and the evaluators call them directly.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from memrl_trl.objectives.baselines import gae_advantages, linear_feature_values, returns_to_go

__all__ = ["BASELINES", "BASELINE_FITS", "WEIGHTS", "advantage_normalization", "baseline_values",
           "discounted_reward_to_go", "masked_rewards", "policy_gradient_surrogate", "policy_gradient_weights",
           "sampled_return", "valid_mask"]

BASELINES = ("none", "leave_one_out", "linear")
#: the estimator's per-step weights: the paper's γ^h-weighted returns (eq. 8), or advantages alone (pytorch-maml-rl)
WEIGHTS = ("discounted", "advantage")
BASELINE_FITS = ("leave_one_out", "in_sample")


def valid_mask(done: torch.Tensor) -> torch.Tensor:
    """True on the steps up to and including each trajectory's first done, False after (time last).

    Args:
        done: ``[..., H]`` bool done flags (``("next", "done")`` with its trailing dim squeezed).

    >>> valid_mask(torch.tensor([False, True, False, True]))
    tensor([ True,  True, False, False])
    """
    d = done.long()
    return (d.cumsum(-1) - d) == 0          # no done strictly before step h


def discounted_reward_to_go(reward: torch.Tensor, gamma: float) -> torch.Tensor:
    """R^h = Σ_{l≥h} γ^l r_l along the last dim (eq. 8; γ^l from the episode start).

    >>> discounted_reward_to_go(torch.tensor([1.0, 1.0, 1.0]), 0.5)
    tensor([1.7500, 0.7500, 0.2500])
    """
    return (_discounts(reward, gamma) * reward).flip(-1).cumsum(-1).flip(-1)


def _discounts(like: torch.Tensor, gamma: float) -> torch.Tensor:
    """γ^h for h < H (the last dim of ``like``)."""
    return gamma ** torch.arange(like.shape[-1], dtype=like.dtype, device=like.device)


def masked_rewards(batch: TensorDictBase, reward_key: NestedKey = ("next", "reward"),
                   done_key: NestedKey = ("next", "done")) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(rewards ``[*T, D, H]`` with those after each trajectory's first done set to 0, the valid mask or ``None``).

    ``None`` (every step counts) when the batch has no ``done_key``.
    """
    reward = batch.get(reward_key).reshape(batch.batch_size)
    done = batch.get(done_key, None)
    if done is None:
        return reward, None
    valid = valid_mask(done.reshape(batch.batch_size))
    return torch.where(valid, reward, 0), valid


def sampled_return(batch: TensorDictBase, gamma: float, reward_key: NestedKey = ("next", "reward"),
                   done_key: NestedKey = ("next", "done"), discounted: bool = True) -> torch.Tensor:
    """Per-task return, mean over the D trajectories of a ``[*T, D, H]`` batch: ``[*T]``.

    Σ_h γ^h r_h (``discounted``) or Σ_h r_h (``discounted=False``, e.g. the undiscounted returns that
    locomotion benchmarks report), over each trajectory's steps up to and including its first done (all steps
    when the batch has no ``done_key``).
    """
    reward, _ = masked_rewards(batch, reward_key, done_key)
    if not discounted:
        return reward.sum(-1).mean(-1)
    return discounted_reward_to_go(reward, gamma)[..., 0].mean(-1)


def _check_gae(baseline: str, gae_lambda: float) -> None:
    if not 0.0 <= gae_lambda <= 1.0:
        raise ValueError(f"gae_lambda (Hydra: estimator.gae_lambda) must be in [0, 1]; got {gae_lambda!r}.")
    if gae_lambda != 1.0 and baseline != "linear":
        raise ValueError(
            f"gae_lambda={gae_lambda} (Hydra: estimator.gae_lambda) computes GAE advantages on the values of the "
            f"linear baseline, so it needs baseline='linear' (estimator.baseline=linear); got "
            f"baseline={baseline!r}. Set estimator.baseline=linear, or estimator.gae_lambda=1."
        )


def _check_weights(weights: str) -> None:
    if weights not in WEIGHTS:
        raise ValueError(f"weights (Hydra: estimator.weights) must be one of {WEIGHTS}; got {weights!r}.")


def baseline_values(reward: torch.Tensor, gamma: float, baseline: str = "none", *, valid: torch.Tensor | None = None,
                    observation: torch.Tensor | None = None, reward_to_go: torch.Tensor | None = None,
                    weights: str = "discounted", in_sample: bool = False) -> torch.Tensor | None:
    """The baseline b^h ``[*T, D, H]`` subtracted from the per-step return, detached.

    Args:
        reward: ``[*T, D, H]`` rewards (those after each trajectory's first done are dropped where ``valid`` is
            given; :func:`masked_rewards`).
        gamma: γ.
        baseline: ``"none"`` (returns ``None``), ``"leave_one_out"`` (mean of the return over the task's other
            trajectories) or ``"linear"`` (the linear feature baseline V_h).
        valid: ``[*T, D, H]`` valid mask (``None``: all steps).
        observation: ``[*T, D, H, *obs]`` states, needed by ``"linear"``.
        reward_to_go: the per-step return if already computed (else computed from ``reward``).
        weights: ``"discounted"``: b is in the units of the paper's R^h = Σ_{l≥h} γ^l r_l (γ^h V_h for the linear
            baseline); ``"advantage"``: in those of G_h = Σ_{l≥h} γ^{l-h} r_l (V_h), as pytorch-maml-rl.
        in_sample: fit the linear baseline on all D trajectories and subtract it from the same ones
            (pytorch-maml-rl) instead of leave-one-trajectory-out.
    """
    if baseline == "none":
        return None
    _check_weights(weights)
    if valid is not None:
        reward = torch.where(valid, reward, 0)
    if baseline not in BASELINES:
        raise ValueError(f"baseline must be one of {BASELINES}; got {baseline!r}.")
    D = reward.shape[-2]
    if D < 2 and not (baseline == "linear" and in_sample):
        raise ValueError(f"the {baseline} baseline needs at least 2 trajectories per task "
                         "(env.num_trajectories >= 2).")
    if baseline == "leave_one_out":
        R = (_per_step_return(reward, gamma, weights) if reward_to_go is None else reward_to_go).detach()
        return (R.sum(-2, keepdim=True) - R) / (D - 1)
    if observation is None:
        raise ValueError("the linear baseline needs the observations (it regresses returns on them): pass "
                         "observation=[*T, D, H, ...].")
    values = linear_feature_values(observation, returns_to_go(reward.detach(), gamma), valid, in_sample=in_sample)
    return values if weights == "advantage" else _discounts(values, gamma) * values


def _per_step_return(reward: torch.Tensor, gamma: float, weights: str) -> torch.Tensor:
    """R^h = Σ_{l≥h} γ^l r_l (``"discounted"``, eq. 8) or G_h = Σ_{l≥h} γ^{l-h} r_l (``"advantage"``)."""
    return discounted_reward_to_go(reward, gamma) if weights == "discounted" else returns_to_go(reward, gamma)


def policy_gradient_weights(reward: torch.Tensor, gamma: float, baseline: str = "none", *,
                            valid: torch.Tensor | None = None, observation: torch.Tensor | None = None,
                            gae_lambda: float = 1.0, reward_to_go: torch.Tensor | None = None,
                            weights: str = "discounted", in_sample: bool = False) -> torch.Tensor:
    """The per-step weights ψ_h of the estimator Σ_h ∇log π(a_h|s_h) ψ_h, ``[*T, D, H]``, detached.

    ``weights="discounted"`` (the paper, eq. 8): ψ_h = R^h - b^h with R^h = Σ_{l≥h} γ^l r_l, or γ^h A_h with A
    the GAE(γ, ``gae_lambda``) advantages on the linear baseline's values when ``gae_lambda`` < 1
    (``baseline="linear"`` only). ``weights="advantage"`` (pytorch-maml-rl): the same without the γ^h factor,
    ψ_h = G_h - b_h with G_h = Σ_{l≥h} γ^{l-h} r_l, or A_h. Zero on invalid steps. ``reward_to_go``, when
    given, must be the per-step return of ``weights``. Other arguments as for :func:`baseline_values`.
    """
    _check_gae(baseline, gae_lambda)
    _check_weights(weights)
    if valid is not None:
        reward = torch.where(valid, reward, 0)
    R = (_per_step_return(reward, gamma, weights) if reward_to_go is None else reward_to_go).detach()
    if gae_lambda != 1.0:
        if observation is None:
            raise ValueError("GAE on the linear baseline needs the observations: pass observation=[*T, D, H, ...].")
        r = reward.detach()
        values = linear_feature_values(observation, returns_to_go(r, gamma), valid, in_sample=in_sample)
        psi = gae_advantages(r, values, valid, gamma, gae_lambda)
        if weights == "discounted":
            psi = _discounts(values, gamma) * psi
    else:
        b = baseline_values(reward, gamma, baseline, valid=valid, observation=observation, reward_to_go=R,
                            weights=weights, in_sample=in_sample)
        psi = R if b is None else R - b
    return psi if valid is None else torch.where(valid, psi, 0)


def advantage_normalization(weights: torch.Tensor, valid: torch.Tensor | None = None,
                            eps: float = 1e-8) -> tuple[torch.Tensor, torch.Tensor]:
    """(shift m ``[*T, 1, 1]``, scale c ``[*T, D, 1]``) such that (ψ - m)·c is pytorch-maml-rl's normalised weight.

    pytorch-maml-rl (``weighted_normalize`` in ``maml_rl/utils/torch_utils.py``, then ``reinforce_loss``)
    standardises each task's advantages with a mean and a variance that are means over episodes of each
    episode's mean over its valid steps (the population variance, no Bessel correction), and averages the
    per-step terms over each episode's valid steps, then over episodes. Here that is
    ψ̂_h = (ψ_h - m) / (σ + eps) / L_j with

        m = mean_j (1/L_j) Σ_{h<L_j} ψ_jh,    σ² = mean_j (1/L_j) Σ_{h<L_j} (ψ_jh - m)²,

    and L_j the number of valid steps of trajectory j, so that the surrogate mean_D Σ_h log π_h ψ̂_h is theirs
    (with equal lengths m and σ are the plain mean and standard deviation over the task's steps). Its gradient is
    free of the rewards' units (a step size means the same on every task and at every stage of training), at
    the price of a small bias (m, σ and L_j come from the same batch).
    """
    w = weights.detach()
    mask = torch.ones_like(w, dtype=torch.bool) if valid is None else valid
    lengths = mask.sum(-1, keepdim=True).clamp_min(1)                                   # [*T, D, 1]

    def episode_weighted_mean(x):                                                       # [*T, 1, 1]
        return (torch.where(mask, x, 0).sum(-1, keepdim=True) / lengths).mean(-2, keepdim=True)

    m = episode_weighted_mean(w)
    var = episode_weighted_mean((w - m) ** 2)
    return m, 1.0 / ((var.sqrt() + eps) * lengths)


def policy_gradient_surrogate(log_prob: torch.Tensor, reward_to_go: torch.Tensor, baseline: str = "none",
                              valid: torch.Tensor | None = None) -> torch.Tensor:
    """Per-task surrogate whose gradient is ∇J̃ (eq. 9): mean over D of Σ_{valid h} log π(a_h|s_h) (R^h - b^h).

    Args:
        log_prob: ``[*T, D, H]`` log π(a_h|s_h; θ), differentiable.
        reward_to_go: ``[*T, D, H]`` R^h, or any per-step weights ψ_h (treated as a constant).
        baseline: ``"none"`` (the paper; use it with weights from :func:`policy_gradient_weights`) or
            ``"leave_one_out"``: b^h_j is the mean of R^h over the other D-1 trajectories of the same task,
            which leaves the estimate unbiased and lowers its variance. ``"linear"`` needs the observations:
            compute its weights with :func:`policy_gradient_weights`.
        valid: ``[*T, D, H]`` bool, the steps that count (:func:`valid_mask`); ``None``: all.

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
    elif baseline == "linear":
        raise ValueError("the linear baseline needs the observations: compute the weights with "
                         "policy_gradient_weights(reward, gamma, 'linear', observation=...) and pass them here with "
                         "baseline='none'.")
    elif baseline != "none":
        raise ValueError(f"baseline must be one of {BASELINES}; got {baseline!r}.")
    if valid is not None:
        log_prob = torch.where(valid, log_prob, 0)
    return (log_prob * R).sum(-1).mean(-1)
