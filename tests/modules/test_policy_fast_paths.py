"""The task-stacked fast paths of the policy network compute what its generic layers compute."""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.modules import make_policy, stack_params


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu", "silu"])
def test_stacked_forward_and_frozen_equal_the_generic_layers(activation):
    actor = make_policy(hidden=16, depth=3, activation=activation, seed=0)
    net = actor.module[0].module
    theta = stack_params(TensorDict.from_module(actor), 3).apply(lambda p: p + 0.3 * torch.randn_like(p))
    obs = torch.randint(-5, 6, (3, 4, 7, 2)).float()
    with theta.to_module(actor, preserve_module_state=False):
        generic = net.net(obs / net.obs_scale)             # TaskBatchedLinear layer by layer
        fast = net(obs)
        frozen = net.frozen()(obs)
    torch.testing.assert_close(fast, generic)
    torch.testing.assert_close(frozen, generic)
    for i in range(3):                                     # row i is task i's own, unstacked policy
        with theta[i].to_module(actor, preserve_module_state=False):
            torch.testing.assert_close(net(obs[i]), fast[i], rtol=1e-5, atol=1e-6)


def test_mismatched_task_dims_are_refused():
    actor = make_policy(hidden=8, seed=0)
    net = actor.module[0].module
    theta = stack_params(TensorDict.from_module(actor), 3)
    with theta.to_module(actor, preserve_module_state=False):
        with pytest.raises(ValueError, match="input batch must start with the parameters' batch"):
            net(torch.zeros(2, 5, 2))
        with pytest.raises(ValueError, match="input batch must start with the parameters' batch"):
            net.frozen()(torch.zeros(2, 5, 2))
