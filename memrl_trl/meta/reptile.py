"""Reptile (Nichol, Achiam, Schulman 2018, "On First-Order Meta-Learning Algorithms", Algorithm 2, batched).

For a batch of B tasks: θ̃_i from K inner policy-gradient steps from w (the inner solver, no proximal term),
then

    w ← w + ε · ((1/B) Σ_i θ̃_i - w).

With ε = αλ this is MEMRL's step 8, w ← (1 - αλ)w + αλ·mean θ̃, with the proximal term -λ/2‖θ - w‖² removed
from the inner problem, so the two methods differ only in what the inner solver maximises.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from memrl_trl.adaptation.proximal import ProximalAscent
from memrl_trl.distributed import TaskShard
from memrl_trl.meta.base import MetaStep, adaptation_metrics
from memrl_trl.meta.common import PolicyGradientMeta, td_norm
from memrl_trl.objectives.estimators import Estimator

__all__ = ["Reptile"]


class Reptile(PolicyGradientMeta):
    """Batched Reptile on the project's env, policy, estimator and inner solver.

    Args:
        policy: the policy; its parameters are w.
        inner: the inner solver (K, β, ν, optimizer) of the plain-PG adaptation.
        epsilon: ε ∈ (0, 1], the outer step size (Reptile's interpolation towards mean θ̃).
        meta_batch_size: B, tasks per iteration.
        estimator: the policy-gradient estimator's settings (:class:`~memrl_trl.objectives.Estimator`).
        meta_optimizer: ``None`` for the plain step, or a ``torch.optim`` class / partial with lr ε that
            receives -(mean θ̃ - w) as w's gradient (Nichol et al. also use Adam this way).
        shard: this process's share of each meta-batch (:class:`~memrl_trl.distributed.TaskShard`; ``None``:
            all B tasks, one process).
    """

    name = "reptile"

    def __init__(self, policy, inner: ProximalAscent, epsilon: float = 0.2, meta_batch_size: int = 2,
                 estimator: Estimator | None = None,
                 meta_optimizer: Callable[..., torch.optim.Optimizer] | None = None, shard: TaskShard | None = None):
        if meta_optimizer is None and not 0 < epsilon <= 1:
            raise ValueError(f"algo.epsilon (Reptile's ε) must be in (0, 1] so that w moves towards mean θ̃ "
                             f"without overshooting; got {epsilon!r}.")
        super().__init__(policy, inner, meta_batch_size=meta_batch_size, estimator=estimator, alpha=epsilon,
                         meta_optimizer=meta_optimizer, lr_name="epsilon", shard=shard)
        self.epsilon = float(epsilon)

    def step(self, sampler) -> MetaStep:
        result = self.adapt(sampler)
        direction = self.task_mean(result.theta) - self.w.data
        self.apply_direction(direction)
        metrics = {**adaptation_metrics(result, self.shard), "train/meta_grad_norm": td_norm(direction)}
        return MetaStep(adaptation=result, meta_gradient=direction, metrics=metrics)
