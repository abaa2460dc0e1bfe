"""MEMRL: meta-reinforcement learning with Moreau envelopes (Algorithm 1).

At every iteration t, for a batch of B tasks i ~ p:
    step 6: θ̃_i ≈ argmax_θ J_i(θ) - λ/2 ‖θ - w‖²   (inner solver, :mod:`memrl_trl.adaptation`)
    step 8: w ← (1 - αλ) w + (αλ / B) Σ_i θ̃_i       i.e. w ← w + α · mean_i λ(θ̃_i - w),
where λ(θ̃_i - w) estimates ∇V_i(w), the gradient of the Moreau envelope V_i. The meta-gradient is first
order: nothing from the inner steps is kept for the outer update, so memory does not grow with K.
With ``meta_optimizer`` set, -mean_i λ(θ̃_i - w) is handed to that optimizer as w's gradient instead
(SGD with lr α is step 8 exactly). With ``alpha_final`` set, α is a schedule α_t (:meth:`MEMRL.alpha_at`): constant
up to a fraction ``alpha_decay_start`` of the T iterations, then linear down to ``alpha_final`` at t = T. The paper
keeps α fixed (Theorem 1 takes α = 1/(2√T)); a step 8 of αλ = 0.5 moves w halfway to the batch's mean θ̃ at every
iteration, so a late decay averages the last iterates instead of keeping the last one's noise. Step 8 is the
meta-step every algorithm shares, :meth:`~memrl_trl.meta.MetaAlgorithm.apply_direction`, along the direction
mean_i λ(θ̃_i - w).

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
        alpha_final: ``None`` for a constant α, or α at t = T, > 0 with α_final·λ ≤ 1 (:meth:`alpha_at`).
        alpha_decay_start: the fraction of the T iterations, in [0, 1), after which α decays linearly.
    """

    name = "memrl"

    def __init__(self, policy, inner: ProximalAscent, lam: float = 2.0, alpha: float = 0.1,
                 meta_batch_size: int = 2, estimator: Estimator | None = None,
                 meta_optimizer: Callable[..., torch.optim.Optimizer] | None = None, shard: TaskShard | None = None,
                 alpha_final: float | None = None, alpha_decay_start: float = 0.0):
        super().__init__(policy, meta_batch_size, shard)
        for key, value in (("alpha", alpha), ("alpha_final", alpha_final)):
            if value is None:
                continue
            if not value > 0:
                raise ValueError(f"algo.{key} (the meta step size α) must be > 0; got {value!r}.")
            if lam > 0 and value * lam > 1:
                raise ValueError(
                    f"algo.{key} * algo.lam must be <= 1 so that step 8, w <- (1 - αλ)w + αλ·mean θ̃, is an "
                    f"average; got α={value}, λ={lam} (αλ={value * lam:g}). Lower algo.{key} to at most {1 / lam:g}."
                )
        if not 0 <= alpha_decay_start < 1:
            raise ValueError(f"algo.alpha_decay_start (the fraction of the iterations after which α decays) must "
                             f"be in [0, 1); got {alpha_decay_start!r}.")
        self.estimator = Estimator() if estimator is None else estimator
        self.loss = self.estimator.moreau_loss(policy, lam)
        self.inner, self.lam, self.alpha = inner, float(lam), float(alpha)
        self.alpha_start = float(alpha)
        self.alpha_final = None if alpha_final is None else float(alpha_final)
        self.alpha_decay_start = float(alpha_decay_start)
        self.init_meta_optimizer(meta_optimizer)

    def alpha_at(self, t: int, iterations: int) -> float:
        """α_t of step t of T: α up to t/T = ``alpha_decay_start``, then linear to ``alpha_final`` at t = T."""
        if self.alpha_final is None:
            return self.alpha_start
        progress = (t / iterations - self.alpha_decay_start) / (1 - self.alpha_decay_start)
        if progress <= 0:
            return self.alpha_start
        return self.alpha_start + (self.alpha_final - self.alpha_start) * min(progress, 1.0)

    def begin_iteration(self, t: int, iterations: int) -> None:
        """Set α to α_t (:meth:`alpha_at`), also as the meta-optimizer's learning rate."""
        self.alpha = self.alpha_at(t, iterations)
        if self.meta_optimizer is not None:
            for group in self.meta_optimizer.param_groups:
                group["lr"] = self.alpha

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
        if self.alpha_final is not None:
            metrics["train/alpha"] = self.alpha
        return MetaStep(adaptation=result, meta_gradient=meta_grad, metrics=metrics)
