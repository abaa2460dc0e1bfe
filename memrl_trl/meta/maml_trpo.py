"""MAML-TRPO: MAML for RL with a trust-region meta-step (Finn et al. 2017, Section 5.3; pytorch-maml-rl's
``maml_rl/metalearners/maml_trpo.py``), the meta-RL baseline the field reports on 2-D navigation and HalfCheetah.

One meta-iteration on B tasks, for task i:

1. adapt: θ_i(w) = w + β ∇̂J_i(w) on a batch D_i ~ π(·; w) (K steps, kept differentiable in w);
2. sample the post-adaptation ("valid") episodes D'_i ~ π(·; θ_i) and freeze π_old,i = π(·; θ_i) on them;
3. the surrogate L(w) = mean_i L_i, L_i = -mean_j (1/L_j) Σ_{valid h} r_h(w) A_h with the importance ratio
   r_h = π(a_h|s_h; θ_i(w)) / π_old,i(a_h|s_h) and the estimator's advantages A of D'_i, and the mean KL
   KL(w) = mean_i mean_j (1/L_j) Σ_{valid h} KL(π(·|s_h; θ_i(w)) ‖ π_old,i(·|s_h));
4. the step direction x ≈ (H + d I)⁻¹ ∇L by conjugate gradient on Hessian-vector products of KL(w), second
   order through the inner step; scaled so that ½ sᵀ H s = δ (max-kl);
5. a backtracking line search over w - ρ^k s (re-adapting from each candidate on the same D_i and scoring on the
   same D'_i) that accepts the first step with a lower L and a KL below δ, else keeps w.

**Hessian-vector products.** At w the adapted policies equal π_old, so ∇_θ KL = 0 and the Hessian of KL(θ(w)) is
exactly Jᵀ F J, with J = ∂θ/∂w = I + β ∇²Ĵ (the inner step's Jacobian) and F the Fisher of π_old on D'_i. The
product is computed in that form (J v by the double-backward trick, F by :func:`~memrl_trl.meta.trust_region.
kl_fisher_product` on the policy alone, Jᵀ by one backward pass), which gives pytorch-maml-rl's double backward
through the whole KL in about half the time (tested equal).

**The inner objective** is the run's estimator as :class:`~memrl_trl.meta.maml.MAML` has it: with
``estimator=peers`` pytorch-maml-rl's ``reinforce_loss``, differentiated through the inner step exactly as they do.
MAML-TRPO samples its batches (``exact=true`` is refused) and returns its post-adaptation episodes as the step's
``post_batch``, which the trainer's training metrics reuse.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch.distributions import kl_divergence

from memrl_trl.adaptation.proximal import ProximalAscent
from memrl_trl.adaptation.source import ExactSource, SampledSource, SamplingSource
from memrl_trl.distributed import TaskShard
from memrl_trl.meta.base import MetaStep, adaptation_metrics
from memrl_trl.meta.common import like, td_norm
from memrl_trl.meta.maml import MAML
from memrl_trl.meta.trust_region import (
    TrustRegion,
    backtracking_line_search,
    conjugate_gradient,
    kl_fisher_product,
    scale_to_trust_region,
)
from memrl_trl.objectives.estimators import Estimator
from memrl_trl.objectives.policy_gradient import _sum_event_dims, policy_gradient_surrogate, sampled_return

__all__ = ["MAMLTRPO", "adapted_kl_product"]


class _Recorded(SampledSource):
    """A source that hands out ``source``'s batches and keeps them, or (``replay``) hands the kept ones out again."""

    def __init__(self, source, batches: list | None = None):
        self.source, self.batches, self.replay = source, [] if batches is None else batches, batches is not None
        self._next = 0

    @property
    def num_tasks(self) -> int:
        return self.source.num_tasks

    def sample(self, params=None):
        if self.replay:
            batch = self.batches[self._next]
            self._next += 1
            return batch
        batch = self.source.sample(params)
        self.batches.append(batch)
        return batch


def _flat(leaves) -> torch.Tensor:
    return torch.cat([x.reshape(-1) for x in leaves])


def _split(vec: torch.Tensor, like_leaves) -> list[torch.Tensor]:
    out, i = [], 0
    for x in like_leaves:
        out.append(vec[i:i + x.numel()].view_as(x))
        i += x.numel()
    return out


def adapted_kl_product(theta: list[torch.Tensor], w: list[torch.Tensor],
                       fisher: Callable[[list[torch.Tensor]], list[torch.Tensor]]) -> Callable[[list], list]:
    """``v ↦ Jᵀ F J v``, the Hessian-vector product of KL(π(·; θ(w)) ‖ π_old) in w at a point where θ(w) gives
    π_old, with J = ∂θ/∂w (``theta`` leaves built from the ``w`` leaves with ``create_graph``) and ``fisher`` the
    Fisher product in θ (:func:`~memrl_trl.meta.trust_region.kl_fisher_product`).

    There the KL's gradient in θ is 0, so the term ∇_θ KL · ∂²θ/∂w² of the full Hessian vanishes and Jᵀ F J is
    exact. J v comes from the double-backward trick (J v = ∂(Jᵀ u)/∂u · v for a dummy u), Jᵀ from one backward.
    """
    u = [torch.zeros_like(x, requires_grad=True) for x in theta]
    jt_u = torch.autograd.grad(theta, w, grad_outputs=u, create_graph=True, allow_unused=True)
    jt_u = [torch.zeros_like(x) if g is None else g for g, x in zip(jt_u, w)]

    def product(v: list[torch.Tensor]) -> list[torch.Tensor]:
        jv = torch.autograd.grad(jt_u, u, grad_outputs=v, retain_graph=True, allow_unused=True)
        jv = [x if g is None else g for g, x in zip(jv, v)]
        return list(torch.autograd.grad(theta, w, grad_outputs=fisher(jv), retain_graph=True))

    return product


class MAMLTRPO(MAML):
    """Second-order MAML with pytorch-maml-rl's TRPO meta-step (see the module docstring).

    Args:
        policy: the policy; its parameters are w.
        inner: the inner solver: K plain steps of size β (``inner=peers``: one step of 0.1, as the peers).
        meta_batch_size: B, tasks per iteration (pytorch-maml-rl: 20 on 2-D navigation, 40 on HalfCheetah).
        estimator: the policy-gradient estimator (:class:`~memrl_trl.objectives.Estimator`; ``estimator=peers``
            is pytorch-maml-rl's).
        max_kl, cg_iters, cg_damping, ls_max_steps, ls_backtrack_ratio: the trust region
            (:class:`~memrl_trl.meta.trust_region.TrustRegion`; the peers' 0.01, 10, 1e-5, 15, 0.8).
        shard: this process's share of each meta-batch (:class:`~memrl_trl.distributed.TaskShard`; ``None``:
            all B tasks, one process).
    """

    name = "maml_trpo"

    def __init__(self, policy, inner: ProximalAscent, meta_batch_size: int = 20, estimator: Estimator | None = None,
                 max_kl: float = 1e-2, cg_iters: int = 10, cg_damping: float = 1e-5, ls_max_steps: int = 15,
                 ls_backtrack_ratio: float = 0.8, shard: TaskShard | None = None):
        self.trust_region = TrustRegion(max_kl, cg_iters, cg_damping, ls_max_steps, ls_backtrack_ratio)
        # alpha is the line search's first step fraction (1); there is no meta-optimizer
        super().__init__(policy, inner, alpha=1.0, meta_batch_size=meta_batch_size, estimator=estimator, shard=shard)

    def _post_adaptation(self, valid: TensorDictBase, theta_old: TensorDictBase):
        """The surrogate and the KL of the post-adaptation batch ``valid`` against π_old = π(·; ``theta_old``):
        a function θ ↦ (L_i ``[B]``, KL_i ``[B]``)."""
        loss = self.loss
        reward, mask = loss.rewards(valid)
        with torch.no_grad():
            old = loss.dist(valid, theta_old.detach())
            old_log_prob = loss._log_prob(old, valid)
            advantages = loss.weights_of(valid, reward, mask)
        lengths = None if mask is None else mask.sum(-1).clamp_min(1)

        def evaluate(theta: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
            dist = loss.dist(valid, theta)
            ratio = torch.exp(loss._log_prob(dist, valid) - old_log_prob)
            surrogate = -policy_gradient_surrogate(ratio, advantages, "none", mask)
            kl = _sum_event_dims(kl_divergence(dist, old), valid.batch_dims)          # [B, D, H]
            if mask is None:
                kl = kl.mean((-2, -1))
            else:
                kl = (torch.where(mask, kl, 0).sum(-1) / lengths).mean(-1)           # peers' weighted_mean
            return surrogate, kl

        return evaluate

    def _adapted(self, source, w: TensorDictBase, create_graph: bool):
        w_rep = w.expand(source.num_tasks).clone().requires_grad_(True)
        theta, result = self.adapt_differentiably(source, w_rep, create_graph=create_graph)
        return w_rep, theta, result

    def step(self, source) -> MetaStep:
        if not isinstance(source, SamplingSource) or isinstance(source, ExactSource):
            raise ValueError("MAML-TRPO samples its train and post-adaptation episodes; it has no exact counterpart "
                             "(run with exact=false).")
        tr, keys = self.trust_region, list(self.w.keys(True, True))
        recorder = _Recorded(source)
        w_rep, theta, result = self._adapted(recorder, self.w.data, create_graph=True)
        valid = source.sample(theta.detach())
        evaluate = self._post_adaptation(valid, theta)
        theta_leaves = [theta.get(k) for k in keys]
        w_leaves = [w_rep.get(k) for k in keys]

        losses, kls = evaluate(theta)
        grads = torch.autograd.grad(losses.sum(), w_leaves, retain_graph=True)
        grad = _flat(self.task_mean(like(w_rep, grads)).values(True, True))
        old_loss = float(self.task_mean(losses.detach()))

        # H v = mean_i J_iᵀ F_i J_i v (see the module docstring)
        phi = theta.detach().clone().requires_grad_(True)
        phi_leaves = [phi.get(k) for k in keys]
        product = adapted_kl_product(theta_leaves, w_leaves,
                                     kl_fisher_product(evaluate(phi)[1].sum(), phi_leaves))
        shared = [self.w.get(k) for k in keys]

        def hvp(vec: torch.Tensor) -> torch.Tensor:
            v = [x.expand_as(t) for x, t in zip(_split(vec, shared), w_leaves)]
            return _flat(self.task_mean(like(w_rep, product(v))).values(True, True)) + tr.cg_damping * vec

        direction = conjugate_gradient(hvp, grad, tr.cg_iters)
        step = scale_to_trust_region(direction, hvp, tr.max_kl).detach()

        old = [p.detach().clone() for p in shared]

        @torch.no_grad()
        def set_w(fraction: float) -> None:
            for p, o, s in zip(shared, old, _split(step, shared)):
                p.copy_(o - fraction * s)

        def candidate(fraction: float) -> tuple[float, float]:
            set_w(fraction)
            _, theta_new, _ = self._adapted(_Recorded(source, recorder.batches), self.w.data, create_graph=False)
            with torch.no_grad():
                loss_new, kl_new = evaluate(theta_new.detach())
            return float(self.task_mean(loss_new)), float(self.task_mean(kl_new))

        fraction, tried, new_loss, new_kl = backtracking_line_search(
            candidate, old_loss, tr.max_kl, tr.ls_max_steps, tr.ls_backtrack_ratio)
        if fraction is None:
            set_w(0.0)
        moved = like(self.w.data, [p.detach() - o for p, o in zip(shared, old)], batch_size=[])
        metrics = {
            **adaptation_metrics(result, self.shard, extra={"train/outer_return": sampled_return(valid,
                                                                                                   self.loss.gamma)}),
            "train/meta_grad_norm": td_norm(moved),
            "train/kl_before": float(self.task_mean(kls.detach())),
            "train/kl_after": new_kl if fraction is not None else 0.0,
            "train/surrogate_improvement": old_loss - new_loss if fraction is not None else 0.0,
            "train/line_search_steps": float(tried if fraction is not None else 0),
        }
        return MetaStep(adaptation=result, meta_gradient=moved, metrics=metrics, post_batch=valid)

    def state_dict(self) -> dict:
        return {"w": self.w.data.clone(), "meta_optimizer": None}


