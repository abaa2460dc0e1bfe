"""Policies, their action distributions and task-batched parameter helpers.

Every policy here takes task-stacked parameters ``[B]`` (``TensorDict.from_module(actor)`` expanded to B tasks and
swapped in with ``to_module``): the built-in networks through task-batched layers (one batched GEMM per layer),
any other ``nn.Module`` through :class:`TaskVmap` (``torch.func.functional_call`` under ``vmap``).
"""

from memrl_trl.modules.distributions import InverseCDFCategorical, normalize_logits
from memrl_trl.modules.functional import ACTOR_DISTRIBUTIONS, TaskVmap, make_actor
from memrl_trl.modules.gaussian import GAUSSIAN_DISTRIBUTIONS, GaussianPolicyNetwork, make_gaussian_policy
from memrl_trl.modules.policy import (
    DISTRIBUTIONS,
    PolicyNetwork,
    TabularSoftmaxNetwork,
    TaskBatchedLinear,
    make_policy,
    make_tabular_policy,
    stack_params,
)

__all__ = ["ACTOR_DISTRIBUTIONS", "DISTRIBUTIONS", "GAUSSIAN_DISTRIBUTIONS", "GaussianPolicyNetwork",
           "InverseCDFCategorical", "PolicyNetwork", "TabularSoftmaxNetwork", "TaskBatchedLinear", "TaskVmap",
           "make_actor", "make_gaussian_policy", "make_policy", "make_tabular_policy", "normalize_logits",
           "stack_params"]
