"""Multi-task policy gradient: one policy for all tasks, J(w) = E_i J_i(w), no inner loop in training.

Each iteration samples D trajectories from π(·; w) on each of the B tasks and ascends

    w ← w + α · (1/B) Σ_i ∇̂J_i(w)        (the paper's estimator, eq. 8-9, per task),

the "pretrain on all tasks, fine-tune later" baseline of meta-RL papers. Adaptation happens only at
evaluation (``adapt``: K plain policy-gradient steps from w with the inner solver), so it shows what
meta-learning adds over a good joint initialisation.
"""

from __future__ import annotations

from memrl_trl.meta.base import MetaStep
from memrl_trl.meta.common import PolicyGradientMeta, no_adaptation, td_norm

__all__ = ["MultiTask"]


class MultiTask(PolicyGradientMeta):
    """Joint policy gradient over the tasks of each meta-batch.

    Args (those of :class:`~memrl_trl.meta.common.PolicyGradientMeta`):
        policy: the policy; its parameters are w.
        inner: the inner solver, used only by ``adapt`` (evaluation).
        alpha: α, the step size (or the meta-optimizer's learning rate).
        meta_batch_size: B, tasks per iteration.
        estimator: the policy-gradient estimator's settings (:class:`~memrl_trl.objectives.Estimator`).
        meta_optimizer: ``None`` for the plain step, or a ``torch.optim`` class / partial.
        shard: this process's share of each meta-batch (:class:`~memrl_trl.distributed.TaskShard`; ``None``:
            all B tasks, one process).
    """

    name = "multitask"

    @classmethod
    def batches_per_iteration(cls, steps: int) -> int:
        """One batch at w: no inner loop in training."""
        return 1

    def step(self, sampler) -> MetaStep:
        theta = self.w.data.expand(sampler.num_tasks)
        grad, diag = self.per_task_gradient(sampler, theta)
        direction = self.task_mean(grad)
        adaptation = no_adaptation(theta.clone(), diag, grad)    # θ̃ = w before this update (theta is a view)
        self.apply_direction(direction)
        metrics = {
            "train/pre_adaptation_return": self.shard.scalar_mean(diag["return"]),
            "train/inner_steps": 0.0,
            "train/meta_grad_norm": td_norm(direction),
        }
        return MetaStep(adaptation=adaptation, meta_gradient=direction, metrics=metrics)
