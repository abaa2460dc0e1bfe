"""Policies and task-batched parameter helpers."""

from memrl_trl.modules.policy import PolicyNetwork, TaskBatchedLinear, make_policy, stack_params

__all__ = ["PolicyNetwork", "TaskBatchedLinear", "make_policy", "stack_params"]
