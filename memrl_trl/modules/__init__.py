"""Policies, their action distribution and task-batched parameter helpers."""

from memrl_trl.modules.distributions import InverseCDFCategorical, normalize_logits
from memrl_trl.modules.policy import (
    DISTRIBUTIONS,
    PolicyNetwork,
    TabularSoftmaxNetwork,
    TaskBatchedLinear,
    make_policy,
    make_tabular_policy,
    stack_params,
)

__all__ = ["DISTRIBUTIONS", "InverseCDFCategorical", "PolicyNetwork", "TabularSoftmaxNetwork", "TaskBatchedLinear",
           "make_policy", "make_tabular_policy", "normalize_logits", "stack_params"]
