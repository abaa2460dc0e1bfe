"""With task streams, a task's trajectories do not depend on the tasks sampled beside it: sampling a meta-batch
whole or in pieces (as the processes of a torchrun job do) gives the same batches, bit for bit, in both backends,
including random resets (the grid's uniform start) and partial resets (point navigation's early ends)."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale

from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv, PointNavigationEnv
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_actor, make_gaussian_policy, make_policy, stack_params
from memrl_trl.streams import TaskStreams

B = 4


def _grid(n):
    return GridNavigationEnv(num_tasks=n, num_trajectories=5, horizon=7, start="uniform", seed=3)


def _point(n):
    return PointNavigationEnv(num_tasks=n, num_trajectories=4, horizon=12, goal_tolerance=0.08, seed=3)


def _plain_normal_actor():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(2, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2),
                              AddStateIndependentNormalScale(2, init_value=-1.2))
    return make_actor(net, distribution="normal")


CASES = {
    "grid": (_grid, lambda: make_policy(hidden=8, seed=0),
             TensorDict(goal=torch.tensor([[4.0, 4.0], [-4.0, 3.0], [2.0, -4.0], [0.0, 1.0]]), batch_size=[B])),
    "point_gaussian_mlp": (_point, lambda: make_gaussian_policy(hidden=8, seed=0, init_std=0.3),
                           TensorDict(goal=torch.tensor([[0.15, 0.0], [-0.1, 0.2], [0.0, -0.05], [0.1, 0.1]]),
                                      batch_size=[B])),
    "point_plain_module": (_point, _plain_normal_actor,
                           TensorDict(goal=torch.tensor([[0.15, 0.0], [-0.1, 0.2], [0.0, -0.05], [0.1, 0.1]]),
                                      batch_size=[B])),
}


def _theta(actor):
    gen = torch.Generator().manual_seed(1)
    return stack_params(TensorDict.from_module(actor).data, B).apply(
        lambda p: p + 0.3 * torch.randn(p.shape, generator=gen))


def _batches(case, backend, slots, iterations=2):
    make_env, make_actor_, tasks = CASES[case]
    env = make_env(len(slots))
    env.set_task(tasks[slots.start:slots.stop])
    actor = make_actor_()
    theta = _theta(actor)[slots.start:slots.stop]
    streams = TaskStreams(seed=11, slots=slots)
    sampler = TrajectorySampler(env, actor, backend=backend, streams=streams)
    out = []
    for t in range(iterations):
        streams.begin(t, 1)
        out.extend(sampler.sample(theta) for _ in range(2))
    sampler.close()
    return out


@pytest.mark.parametrize("backend", ["collector", "direct"])
@pytest.mark.parametrize("case", list(CASES))
def test_a_meta_batch_sampled_in_pieces_is_the_meta_batch_sampled_whole(case, backend):
    whole = _batches(case, backend, range(0, B))
    pieces = [_batches(case, backend, range(0, 3)), _batches(case, backend, range(3, 4))]
    ended_early = 0
    for full, first, last in zip(whole, *pieces):
        joined = torch.cat([first, last])
        for key in full.keys(True, True):
            assert torch.equal(full[key], joined[key]), key
        ended_early += int(full["next", "terminated"].any())
        # the tasks' streams differ: task 0's actions are not task 1's
        assert not torch.equal(full["action"][0], full["action"][1])
    if case.startswith("point"):
        assert ended_early > 0       # partial resets happened, and did not shift another task's stream


@pytest.mark.parametrize("case", list(CASES))
def test_both_backends_draw_the_same_batches_from_the_task_streams(case):
    for a, b in zip(_batches(case, "collector", range(0, B)), _batches(case, "direct", range(0, B))):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert torch.equal(a[key], b[key]), key


def test_memrls_adaptation_of_a_task_does_not_depend_on_the_tasks_beside_it():
    """Step 6 on the whole meta-batch, or on two pieces of it, gives the same θ̃_i (the inner solves are
    per task, and so are their random numbers)."""
    _, _, tasks = CASES["grid"]

    def adapt(slots):
        env = _grid(len(slots))
        env.set_task(tasks[slots.start:slots.stop])
        actor = make_policy(hidden=8, seed=0)
        algo = MEMRL(actor, ProximalAscent(steps=3, beta=0.5), lam=2.0, alpha=0.1, meta_batch_size=len(slots))
        streams = TaskStreams(seed=5, slots=slots)
        streams.begin(1, 1)
        return algo.adapt(TrajectorySampler(env, actor, backend="direct", streams=streams)).theta

    whole = adapt(range(0, B))
    joined = torch.cat([adapt(range(0, 1)), adapt(range(1, B))])
    for key in whole.keys(True, True):
        assert torch.equal(whole[key], joined[key]), key
    assert not torch.equal(whole[key][0], whole[key][1])


def test_the_sampler_refuses_streams_that_do_not_fit_its_env():
    env = _grid(3)
    with pytest.raises(ValueError, match="one stream slot per task"):
        TrajectorySampler(env, make_policy(hidden=8, seed=0), streams=TaskStreams(seed=0, slots=2))
