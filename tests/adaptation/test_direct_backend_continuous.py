"""backend="direct" on a continuous family: the Collector's batches for Gaussian policies, including episodes that
end early (the Collector's partial resets), for the task-batched Gaussian MLP and for a plain-nn.Module actor."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale

from memrl_trl.adaptation import TrajectorySampler
from memrl_trl.envs import PointNavigationEnv
from memrl_trl.modules import make_actor, make_gaussian_policy, stack_params

GOALS = torch.tensor([[0.15, 0.0], [-0.1, 0.2], [0.0, -0.05]])


def _actor(kind):
    if kind == "gaussian_mlp":
        return make_gaussian_policy(hidden=8, seed=0, init_std=0.3)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 8), torch.nn.LayerNorm(8), torch.nn.Tanh(), torch.nn.Linear(8, 2),
                              AddStateIndependentNormalScale(2, init_value=-1.2))
    return make_actor(net, distribution="normal")


def _batches(backend, kind, tol, n=3):
    torch.manual_seed(0)
    env = PointNavigationEnv(num_tasks=3, num_trajectories=4, horizon=12, goal_tolerance=tol, goals=GOALS)
    actor = _actor(kind)
    sampler = TrajectorySampler(env, actor, backend=backend)
    theta = stack_params(TensorDict.from_module(actor).data, 3).apply(lambda p: p + 0.3 * torch.randn_like(p))
    out = []
    for k in range(n):
        if k == 1:
            sampler.set_tasks(TensorDict(goal=GOALS.flip(0), batch_size=[3]))
        out.append(sampler.sample(theta))
    sampler.close()
    return out


@pytest.mark.parametrize("kind", ["gaussian_mlp", "plain_module"])
@pytest.mark.parametrize("tol", [None, 0.08])
def test_direct_batches_are_the_collectors(kind, tol):
    ended_early = 0
    for a, b in zip(_batches("collector", kind, tol), _batches("direct", kind, tol)):
        assert a.batch_size == b.batch_size == torch.Size([3, 4, 12])
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
        ended_early += int(b["next", "terminated"].any())
    if tol is not None:
        assert ended_early > 0          # some episodes did end early and were restarted in both backends
