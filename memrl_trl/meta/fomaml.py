"""First-order MAML (Finn et al. 2017, Section 5.2; Nichol et al. 2018): MAML with the second-order terms dropped.

For task i: θ̃_i from K inner policy-gradient steps from w (the inner solver, detached), then a fresh outer
batch D'_i ~ π(·; θ̃_i) and the meta-step

    w ← w + α · (1/B) Σ_i ∇̂J_i(θ̃_i),

i.e. MAML's meta-gradient Π_k (I + β∇²J_i(θ^k)) ∇J_i(θ^K) with every Hessian term removed (dθ̃/dw taken as I).
Memory does not grow with K: nothing of the inner steps is kept.
"""

from __future__ import annotations

from memrl_trl.meta.common import PolicyGradientMeta

__all__ = ["FOMAML"]


class FOMAML(PolicyGradientMeta):
    """First-order MAML; the inner solver may be any first-order method (``inner=sgd`` or ``inner=adam``).

    Args (those of :class:`~memrl_trl.meta.common.PolicyGradientMeta`):
        policy: the policy; its parameters are w.
        inner: the inner solver (K, β, ν, optimizer) of the plain-PG adaptation.
        alpha: α, the meta step size (or the meta-optimizer's learning rate).
        meta_batch_size: B, tasks per iteration.
        estimator: the policy-gradient estimator's settings (:class:`~memrl_trl.objectives.Estimator`).
        meta_optimizer: ``None`` for the plain step, or a ``torch.optim`` class / partial.
        shard: this process's share of each meta-batch (:class:`~memrl_trl.distributed.TaskShard`; ``None``:
            all B tasks, one process).
    """

    name = "fomaml"

    @classmethod
    def batches_per_iteration(cls, steps: int) -> int:
        """K + 1: the inner steps and the outer batch at θ̃."""
        return int(steps) + 1

    def meta_gradient(self, sampler):
        """(1/B) Σ_i ∇̂J_i(θ̃_i) on a fresh outer batch, the adaptation, and the outer diagnostics."""
        result = self.adapt(sampler)
        grad, outer = self.per_task_gradient(sampler, result.theta)
        return self.task_mean(grad), result, outer
