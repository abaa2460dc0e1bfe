"""backend="direct" gives the Collector's batches: same keys, shapes, dtypes, names and, from the same seeds,
the same values (so the same distribution, and runs that do not depend on the backend)."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import ProbabilisticActor

from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_policy, stack_params


def _batches(backend, start, goals, n=3, seed=0):
    torch.manual_seed(seed)
    env = GridNavigationEnv(num_tasks=3, num_trajectories=4, horizon=6, start=start, goals=goals, seed=1)
    actor = make_policy(hidden=8, seed=0)
    sampler = TrajectorySampler(env, actor, backend=backend)
    theta = stack_params(TensorDict.from_module(actor), 3).apply(lambda p: p + 0.5 * torch.randn_like(p))
    out = []
    for k in range(n):
        if k == 1:
            sampler.set_tasks(goals.flip(0))          # new goals take effect at the next batch in both
        out.append(sampler.sample(theta if k != 2 else None))
    sampler.close()
    return out


@pytest.mark.parametrize("start", [(0, 0), "uniform"])
def test_direct_batches_are_the_collectors(paper_goals, start):
    for a, b in zip(_batches("collector", start, paper_goals), _batches("direct", start, paper_goals)):
        assert a.batch_size == b.batch_size == torch.Size([3, 4, 6])
        assert a.names == b.names
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            assert torch.equal(a[key], b[key]), key


def test_a_meta_iteration_does_not_depend_on_the_backend(paper_goals):
    ws = []
    for backend in ("collector", "direct"):
        torch.manual_seed(0)
        actor = make_policy(hidden=8, seed=0)
        algo = MEMRL(actor, ProximalAscent(steps=3, beta=0.05), meta_batch_size=3)
        env = GridNavigationEnv(3, 5, horizon=6, goals=paper_goals, start="uniform", seed=3)
        sampler = TrajectorySampler(env, actor, backend=backend)
        for _ in range(2):
            algo.step(sampler)
        ws.append(algo.w.data.clone())
    for key in ws[0].keys(True, True):
        torch.testing.assert_close(ws[0][key], ws[1][key], rtol=0, atol=0)


def test_direct_backend_refuses_policies_it_cannot_run():
    env = GridNavigationEnv(2, 3, horizon=4)
    actor = make_policy(hidden=8)
    odd = ProbabilisticActor(actor.module[0], in_keys=["logits"], out_keys=["action"],
                             distribution_class=torch.distributions.Categorical, return_log_prob=True)
    with pytest.raises(TypeError, match="use backend='collector'"):
        TrajectorySampler(env, odd, backend="direct")
    with pytest.raises(TypeError, match="use backend='collector'"):
        TrajectorySampler(env, actor.module[0], backend="direct")
    with pytest.raises(ValueError, match="backend must be one of"):
        TrajectorySampler(env, actor, backend="fast")


def test_direct_backend_restores_the_policys_parameters(paper_goals):
    env = GridNavigationEnv(3, 3, horizon=4, goals=paper_goals)
    actor = make_policy(hidden=8, seed=0)
    before = TensorDict.from_module(actor).data.clone()
    sampler = TrajectorySampler(env, actor, backend="direct")
    theta = stack_params(before, 3).apply(lambda p: p + 1.0)
    sampler.sample(theta)
    assert (TensorDict.from_module(actor).data == before).all()
