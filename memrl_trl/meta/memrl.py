"""MEMRL: meta-reinforcement learning with Moreau envelopes (Algorithm 1).

At every iteration t, for a batch of B tasks i ~ p:
    step 6: θ̃_i ≈ argmax_θ J_i(θ) - λ/2 ‖θ - w‖²   (inner solver, :mod:`memrl_trl.adaptation`)
    step 8: w ← (1 - αλ) w + (αλ / B) Σ_i θ̃_i       i.e. w ← w + α · mean_i λ(θ̃_i - w),
where λ(θ̃_i - w) estimates ∇V_i(w), the gradient of the Moreau envelope V_i. The meta-gradient is first
order: nothing from the inner steps is kept for the outer update, so memory does not grow with K.
With ``meta_optimizer`` set, -mean_i λ(θ̃_i - w) is handed to that optimizer as w's gradient instead
(SGD with lr α is step 8 exactly). Step 8 is the meta-step every algorithm shares,
:meth:`~memrl_trl.meta.MetaAlgorithm.apply_direction`, along the direction mean_i λ(θ̃_i - w).

Step 6's objective is :class:`~memrl_trl.objectives.MoreauProximalLoss`, read through the objective source
(:mod:`memrl_trl.adaptation.source`): F̃_i from a fresh batch with a trajectory sampler, the exact
F_i = J_i - λ/2‖θ - w‖² with an exact oracle (``exact=true``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase

from memrl_trl.adaptation.proximal import AdaptationResult, ProximalAscent
from memrl_trl.distributed import TaskShard
from memrl_trl.meta.base import MetaAlgorithm, MetaStep, adaptation_metrics
from memrl_trl.meta.common import td_norm
from memrl_trl.objectives.estimators import Estimator
from memrl_trl.objectives.moreau import envelope_gradient

__all__ = ["MEMRL"]


class MEMRL(MetaAlgorithm):
    """Algorithm 1 of the paper on TorchRL components.

    Args:
        policy: the policy (``ProbabilisticActor``); its parameters are the meta-parameters w.
        inner: the inner solver (K, β, ν).
        lam: λ > 0, the Moreau proximal weight (paper: 2).
        alpha: α > 0 with α·λ ≤ 1, the meta step size (paper: 0.1).
        meta_batch_size: B, tasks per iteration (paper: 2).
        estimator: the policy-gradient estimator's settings (:class:`~memrl_trl.objectives.Estimator`; ``None``:
            the paper's eq. 8-9 with γ = 0.99). An ``entropy_coeff`` > 0 there adds c·Ĥ_i(θ) to the inner objective.
        meta_optimizer: ``None`` for step 8 as written, or a ``torch.optim`` class / partial taking
            ``(params, lr=alpha)`` that receives -mean_i λ(θ̃_i - w) as the gradient of w.
        shard: this process's share of each meta-batch (:class:`~memrl_trl.distributed.TaskShard`; ``None``:
            all B tasks, one process).
    """

    name = "memrl"

    def __init__(self, policy, inner: ProximalAscent, lam: float = 2.0, alpha: float = 0.1,
                 meta_batch_size: int = 2, estimator: Estimator | None = None,
                 meta_optimizer: Callable[..., torch.optim.Optimizer] | None = None, shard: TaskShard | None = None):
        super().__init__(policy, meta_batch_size, shard)
        if not alpha > 0:
            raise ValueError(f"algo.alpha (the meta step size α) must be > 0; got {alpha!r}.")
        if lam > 0 and alpha * lam > 1:
            raise ValueError(
                f"algo.alpha * algo.lam must be <= 1 so that step 8, w <- (1 - αλ)w + αλ·mean θ̃, is an "
                f"average; got α={alpha}, λ={lam} (αλ={alpha * lam:g}). Lower algo.alpha to at most {1 / lam:g}."
            )
        self.estimator = Estimator() if estimator is None else estimator
        self.loss = self.estimator.moreau_loss(policy, lam)
        self.inner, self.lam, self.alpha = inner, float(lam), float(alpha)
        self.init_meta_optimizer(meta_optimizer)

    @property
    def w(self) -> TensorDictBase:
        return self.loss.actor_network_params

    def adapt(self, sampler, steps: int | None = None,
              on_iterate: Callable[[TensorDictBase], None] | None = None) -> AdaptationResult:
        """Step 6 for every task set in ``sampler``: θ̃_i ≈ argmax F̃_i(·; w), all tasks at once (sampled F̃_i, or
        the exact F_i from an exact oracle; ``on_iterate``: see :meth:`~memrl_trl.meta.MetaAlgorithm.adapt`)."""
        w = self.w.data.expand(sampler.num_tasks)
        return self.inner.solve(w, lambda theta: sampler.estimate(self.loss, theta, anchor=w), steps=steps,
                                on_iterate=on_iterate)

    @torch.no_grad()
    def meta_update(self, theta_tilde: TensorDictBase) -> TensorDictBase:
        """Step 8: w ← w + α · mean_i λ(θ̃_i - w) = (1 - αλ) w + (αλ/B) Σ_i θ̃_i. Returns the meta-gradient.

        The mean is over the whole meta-batch (:meth:`task_mean`), so with the tasks split across processes
        ``theta_tilde`` holds this process's θ̃_i only."""
        meta_grad = self.task_mean(envelope_gradient(theta_tilde, self.w.data, self.lam))
        self.apply_direction(meta_grad)
        return meta_grad

    def step(self, sampler) -> MetaStep:
        result = self.adapt(sampler)
        meta_grad = self.meta_update(result.theta)
        metrics = {**adaptation_metrics(result, self.shard), "train/meta_grad_norm": td_norm(meta_grad)}
        return MetaStep(adaptation=result, meta_gradient=meta_grad, metrics=metrics)
