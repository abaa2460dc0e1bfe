"""MAML for RL (Finn et al. 2017), second order, with a DiCE surrogate for the inner trajectories.

For task i, K inner steps of policy-gradient ascent from θ⁰ = w, kept differentiable in w:

    θ^{k+1}_i = θ^k_i + β ∇̂J_i(θ^k_i),      D^k_i ~ π(·; θ^k_i),

and the meta-objective is the post-adaptation return (1/B) Σ_i J_i(θ^K_i(w)), ascended along

    ∇_w J_i(θ^K_i) = Π_{k<K} (I + β ∇̂²J_i(θ^k_i)) ∇̂J_i(θ^K_i)        (outer batch D'_i ~ π(·; θ^K_i)).

**Estimator.** D^k depends on θ^k and hence on w, so the derivative of the inner gradient estimate must
include that dependence: differentiating the usual surrogate Σ_h log π(a_h|s_h) R^h twice gives only
Σ_h ∇²log π R^h and drops the score-function term Σ_h (Σ_{t≤h} ∇log π_t)(Σ_{t≤h} ∇log π_t)ᵀ γ^h r_h. The
inner objective here is the DiCE surrogate (Foerster et al. 2018, "DiCE: The Infinitely Differentiable
Monte Carlo Estimator", eq. for the magic box 𝔐(x) = exp(x - ⊥x)):

    L_i(θ) = mean over D^k of Σ_h 𝔐(Σ_{t≤h} log π(a_t|s_t; θ)) γ^h r_h,

whose value is the sampled return, whose gradient is exactly the paper's estimator (eq. 8-9, reward-to-go
with γ^l from the episode start), and whose Hessian is an unbiased estimate of ∇²J_i including the
score-function term (the "DiCE" estimator of Rothfuss et al. 2019, ProMP, Section 4, there compared with their
lower-variance but biased LVC estimator). With ``baseline="leave_one_out"`` or ``"linear"`` the baseline b^h
(the mean of R^h over the task's other trajectories, or γ^h V_h of the leave-one-trajectory-out linear feature
baseline) enters as Σ_h (1 - 𝔐(log π_h)) b^h (Mao et al. 2019, "A Baseline for Any Order Gradient Estimation
in Stochastic Computation Graphs"), which leaves the value and the unbiasedness of every derivative unchanged.
GAE advantages (``gae_lambda`` < 1) are not a baseline term of that kind, so MAML refuses them. Steps after a
trajectory's first done (auto-reset episodes inside the window) are masked out of the surrogate: their rewards
are 0 and their log-probs constants.

With ``exact=true`` the inner and outer J_i are the exact DP values (:class:`~memrl_trl.exact.ExactOracle`),
and the meta-gradient is autograd through the exact J and the K inner steps. The inner objective is a
:class:`DiceObjective`, read through the objective source (:mod:`memrl_trl.adaptation.source`), which picks the
surrogate or the exact J without MAML asking.

**What MAML shares with the other algorithms.** The meta-step
(:meth:`~memrl_trl.meta.MetaAlgorithm.apply_direction`), the ν stop rule and divergence check of every inner step
(:meth:`~memrl_trl.adaptation.ProximalAscent.stop_rule`) and, at evaluation, the plain-PG ``adapt``. Its
training loop (:meth:`MAML.adapt_differentiably`) stays its own. It must keep every step's graph, so it builds
θ^{k+1} out of place, while :meth:`~memrl_trl.adaptation.ProximalAscent.solve` updates θ in place under
``no_grad``, which is what keeps MEMRL's memory flat in K. It also ascends the DiCE value directly, while the
solver minimises -F̃, optionally with a ``torch.optim`` optimizer.

Memory: every θ^k and the graph of every inner gradient are kept for the outer backward pass, so MAML's
memory grows linearly with K — unlike MEMRL's (the point of ``benchmarks/memory_time.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from memrl_trl.adaptation.proximal import AdaptationResult, ProximalAscent, per_task_norm
from memrl_trl.distributed import TaskShard
from memrl_trl.meta.common import PolicyGradientMeta, like
from memrl_trl.objectives.estimators import Estimator
from memrl_trl.objectives.policy_gradient import (
    PolicyGradientLoss,
    advantage_normalization,
    baseline_values,
    discounted_reward_to_go,
    policy_gradient_surrogate,
)

__all__ = ["MAML", "DiceObjective", "dice_surrogate", "magic_box"]


def magic_box(x: torch.Tensor) -> torch.Tensor:
    """DiCE's 𝔐(x) = exp(x - ⊥x): equals 1, and ∇𝔐(x) = 𝔐(x) ∇x to every order."""
    return torch.exp(x - x.detach())


def dice_surrogate(log_prob: torch.Tensor, reward: torch.Tensor, gamma: float, baseline: str = "none",
                   valid: torch.Tensor | None = None, observation: torch.Tensor | None = None,
                   normalize: bool = False) -> torch.Tensor:
    """Per-task DiCE objective for ``[*T, D, H]`` log-probs and rewards: ``[*T]``.

    mean over D of Σ_h 𝔐(Σ_{t≤h} log π_t) γ^h r_h  [+ Σ_h (1 - 𝔐(log π_h)) b^h with a baseline], where b^h is
    :func:`~memrl_trl.objectives.policy_gradient.baseline_values`: the mean of R^h = Σ_{l≥h} γ^l r_l over the
    other trajectories of the task (``"leave_one_out"``), or γ^h V_h of the linear feature baseline
    (``"linear"``, which needs ``observation``). ``valid`` (``[*T, D, H]``, :func:`valid_mask`) drops the steps
    after each trajectory's first done: their rewards count 0 and their log-probs are constants.

    ``normalize``: with (m, c) of :func:`~memrl_trl.objectives.advantage_normalization` on the weights
    ψ_h = R^h - b^h, each trajectory's objective is c·[Σ_h 𝔐(Σ_{t≤h} log π_t) γ^h r_h + Σ_h (1 - 𝔐(log π_h))(b^h + m)]:
    its gradient is Σ_h ∇log π_h (ψ_h - m)·c, the normalised estimator, and its Hessian is the DiCE Hessian
    scaled by the (detached) c.
    """
    if valid is not None:
        log_prob = torch.where(valid, log_prob, 0)
        reward = torch.where(valid, reward, 0)
    disc = gamma ** torch.arange(reward.shape[-1], dtype=reward.dtype, device=reward.device)
    value = (magic_box(log_prob.cumsum(-1)) * (disc * reward).detach()).sum(-1)
    b = baseline_values(reward.detach(), gamma, baseline, valid=valid, observation=observation)
    if normalize:
        R = discounted_reward_to_go(reward.detach(), gamma)
        psi = R if b is None else R - b
        if valid is not None:
            psi = torch.where(valid, psi, 0)
        m, c = advantage_normalization(psi, valid)
        b = m.expand_as(R) if b is None else b + m
        if valid is not None:
            b = torch.where(valid, b, 0)
    if b is not None:
        value = value + ((1.0 - magic_box(log_prob)) * b).sum(-1)
    if normalize:
        value = value * c.squeeze(-1)
    return value.mean(-1)


class DiceObjective:
    """MAML's inner objective for the objective-source protocol (:mod:`memrl_trl.adaptation.source`).

    Both entry points return (per-task value ``[B]`` whose derivatives estimate those of J_i, detached
    diagnostics ``objective``, ``return`` and ``return_mean``): ``objective(batch, params=θ)`` is the DiCE
    surrogate of a batch D ~ π(·; θ_i) (:func:`dice_surrogate`), and ``objective.exact(J, params=θ)`` is J_i(θ_i).

    Args:
        loss: the policy-gradient loss whose settings (γ, baseline, normalisation, weights) it uses and whose
            log-probs, done-masked rewards and observations it reads. With ``weights="advantage"`` the value is
            the loss's own surrogate mean_D Σ_h log π_h ψ_h (pytorch-maml-rl's inner loss, differentiated as is)
            instead of DiCE's.
    """

    def __init__(self, loss: PolicyGradientLoss):
        self.loss = loss

    def __call__(self, batch: TensorDictBase, params: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase]:
        loss = self.loss
        reward, valid = loss.rewards(batch)            # zero after each trajectory's first done
        log_prob = loss.log_prob(batch, params)
        if loss.weights == "advantage":
            value = policy_gradient_surrogate(log_prob, loss.weights_of(batch, reward, valid), "none", valid)
        else:
            value = dice_surrogate(log_prob, reward, loss.gamma, loss.baseline, valid=valid,
                                   observation=loss.observation(batch), normalize=loss.normalize_advantages)
        ret = discounted_reward_to_go(reward, loss.gamma)[..., 0].mean(-1)
        diag = TensorDict(objective=value.detach(), **{"return": ret}, return_mean=ret.mean(),
                          batch_size=[])
        return value, diag

    def exact(self, J: torch.Tensor, params: TensorDictBase | None = None) -> tuple[torch.Tensor, TensorDictBase]:
        """J_i(θ_i) itself: its derivatives are the exact ones (``params`` is unused: J already depends on it)."""
        return J, TensorDict(objective=J.detach(), **{"return": J.detach()}, return_mean=J.detach().mean())


def _masked(active: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return active.to(p.dtype).view(*active.shape, *[1] * (p.dim() - active.dim()))


class MAML(PolicyGradientMeta):
    """Second-order MAML for RL on the project's env, policy, estimator and inner solver settings.

    Args:
        policy: the policy; its parameters are w.
        inner: the inner solver: MAML uses its K, β and ν with plain gradient ascent (it differentiates
            through the update, so ``inner.optimizer`` must be null, i.e. ``inner=sgd``).
        alpha: α, the meta step size on the meta-gradient (or the meta-optimizer's learning rate).
        meta_batch_size: B, tasks per iteration.
        estimator: the policy-gradient estimator's settings (:class:`~memrl_trl.objectives.Estimator`). With the
            paper's weights (``weights="discounted"``) the inner objective is the DiCE surrogate with the
            estimator's baseline (Mao et al. 2019) and normalisation (:func:`dice_surrogate`); with
            ``weights="advantage"`` (``estimator=peers``) it is the estimator's own surrogate differentiated through
            the inner step, as pytorch-maml-rl does (its Hessian lacks DiCE's score-function term). GAE
            (``gae_lambda`` < 1) and an entropy bonus are refused with the DiCE surrogate.
        meta_optimizer: ``None`` for w ← w + α ∇_w J, or a ``torch.optim`` class / partial.
        shard: this process's share of each meta-batch (:class:`~memrl_trl.distributed.TaskShard`; ``None``:
            all B tasks, one process).

    ``adapt`` (evaluation) runs the same K plain-PG steps without keeping the graph.
    """

    name = "maml"

    def __init__(self, policy, inner: ProximalAscent, alpha: float = 0.1, meta_batch_size: int = 2,
                 estimator: Estimator | None = None,
                 meta_optimizer: Callable[..., torch.optim.Optimizer] | None = None, shard: TaskShard | None = None):
        estimator = Estimator() if estimator is None else estimator
        if estimator.weights == "discounted" and estimator.gae_lambda != 1.0:
            raise ValueError(f"MAML's DiCE surrogate takes a baseline, not GAE advantages; set "
                             f"estimator.gae_lambda=1 (got {estimator.gae_lambda!r}).")
        if estimator.weights == "discounted" and estimator.entropy_coeff:
            raise ValueError(f"MAML's DiCE surrogate has no entropy bonus; set estimator.entropy_coeff=0 "
                             f"(got {estimator.entropy_coeff!r}).")
        if inner.optimizer is not None:
            raise ValueError(
                "MAML differentiates through plain gradient-ascent inner steps, so the inner solver must have "
                "optimizer: null (use inner=sgd); FO-MAML and Reptile accept any inner optimizer."
            )
        super().__init__(policy, inner, meta_batch_size=meta_batch_size, estimator=estimator, alpha=alpha,
                         meta_optimizer=meta_optimizer, shard=shard)
        self.dice = DiceObjective(self.loss)

    def inner_objective(self, source, theta: TensorDictBase) -> tuple[torch.Tensor, TensorDictBase]:
        """(per-task value ``[B]`` whose derivatives estimate those of J_i, detached diagnostics).

        Sampled: the DiCE surrogate on a fresh batch D ~ π(·; θ_i). Exact: J_i(θ_i) itself (:class:`DiceObjective`
        through ``source.estimate``).
        """
        return source.estimate(self.dice, theta)

    def adapt_differentiably(self, source, w: TensorDictBase, steps: int | None = None,
                             create_graph: bool = True) -> tuple[TensorDictBase, AdaptationResult]:
        """θ^K(w) ``[B]`` with its graph to ``w`` (``create_graph``), and the detached adaptation record."""
        K = self.inner.steps if steps is None else int(steps)
        B = source.num_tasks
        theta = w.expand(B) if w.batch_dims == 0 else w
        keys = list(theta.keys(True, True))
        dev = theta.get(keys[0]).device                  # the per-task bookkeeping lives with θ (CPU or GPU)
        active = torch.ones(B, dtype=torch.bool, device=dev)
        taken = torch.zeros(B, dtype=torch.long, device=dev)
        history = []
        gnorm = torch.zeros(B, device=dev)
        for step in range(K):
            value, diag = self.inner_objective(source, theta)
            leaves = [theta.get(k) for k in keys]
            grads = torch.autograd.grad(value.sum(), leaves, create_graph=create_graph)
            gnorm = per_task_norm([g.detach() for g in grads], 1)
            history.append(diag.set("grad_norm", gnorm))
            any_active, _ = self.inner.stop_rule(step, gnorm, active, w)   # the solver's ν rule and NaN check
            if not any_active:
                break
            nxt = TensorDict(batch_size=[B])
            for k, p, g in zip(keys, leaves, grads):
                nxt.set(k, p + self.inner.beta * _masked(active, p) * g)   # θ + β ∇̂J (ascent)
            theta = nxt
            taken += active.long()
        result = AdaptationResult(theta=theta.detach(), steps=taken, grad_norm=gnorm,
                                  history=TensorDict.stack(history))
        return theta, result

    @classmethod
    def batches_per_iteration(cls, steps: int) -> int:
        """K + 1: the inner steps and the outer batch at θ^K."""
        return int(steps) + 1

    def meta_gradient(self, source) -> tuple[TensorDictBase, AdaptationResult, TensorDictBase]:
        """(∇_w (1/B) Σ_i J̃_i(θ^K_i(w)), the adaptation, the outer diagnostics) on the tasks set in ``source``.

        Each task adapts from its own copy w_i = w, so autograd gives the per-task meta-gradients
        ∇_{w_i} J̃_i(θ^K_i(w_i)) ``[B]``, whose mean over the meta-batch (:meth:`task_mean`) is the meta-gradient:
        the tasks may then be split across processes like any other algorithm's."""
        w = self.w.data.expand(source.num_tasks).clone().requires_grad_(True)
        theta_K, result = self.adapt_differentiably(source, w)
        outer = self.objective(source, theta_K)
        leaves = list(w.values(True, True))
        grads = torch.autograd.grad(outer["loss_objective"], leaves)
        per_task = like(w, [g.neg_() for g in grads])      # ascent on J̃_i(θ^K_i(w_i)), task i in row i
        return self.task_mean(per_task), result, outer.exclude("loss_objective").detach()
