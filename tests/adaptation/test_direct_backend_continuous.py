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


def _cheetah_batches(cls, field, backend, streams, n=3):
    """Batches of a HalfCheetah env (simulator=rollout) through one backend, with a task change between them."""
    from memrl_trl.streams import TaskStreams

    torch.manual_seed(0)
    env = cls(num_tasks=2, num_trajectories=3, horizon=6, seed=1)
    env.set_task(TensorDict({field: torch.tensor([0.5, -1.0])}, batch_size=[2]))
    actor = make_gaussian_policy(obs_dim=17, action_dim=6, hidden=8, seed=0)
    theta = stack_params(TensorDict.from_module(actor).data, 2).apply(lambda p: p + 0.1 * torch.randn_like(p))
    st = TaskStreams(seed=3, slots=2) if streams else None
    sampler = TrajectorySampler(env, actor, backend=backend, streams=st)
    out = []
    for k in range(n):
        if st is not None:
            st.begin(k, 1)
        if k == 1:
            sampler.set_tasks(TensorDict({field: torch.tensor([1.0, 0.2])}, batch_size=[2]))
        out.append(sampler.sample(theta))
    sampler.close()
    return out


@pytest.mark.parametrize("streams", [False, True], ids=["torch-generators", "task-streams"])
@pytest.mark.parametrize("family", ["vel", "dir"])
def test_direct_batches_of_the_half_cheetahs_are_the_collectors(family, streams):
    """The HalfCheetahs' transition() steps the sub-envs' MuJoCo states (simulator=rollout) and advance_reset_rng()
    draws a reset's seeds: the direct backend's batches are the Collector's, bit for bit, across a task change."""
    from memrl_trl.envs import HalfCheetahDirEnv, HalfCheetahVelEnv

    cls, field = (HalfCheetahVelEnv, "velocity") if family == "vel" else (HalfCheetahDirEnv, "direction")
    collector, direct = (_cheetah_batches(cls, field, backend, streams) for backend in ("collector", "direct"))
    for a, b in zip(collector, direct):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
    assert not torch.equal(a["observation"][:, :, 1], a["observation"][:, :, 0])      # the physics moved


def test_direct_backend_refuses_simulator_envs_without_a_transition():
    from memrl_trl.envs import AntDirEnv, HalfCheetahVelEnv

    actor = make_gaussian_policy(obs_dim=17, action_dim=6, hidden=8, seed=0)
    with pytest.raises(TypeError, match="sampler_backend=collector"):
        TrajectorySampler(HalfCheetahVelEnv(num_tasks=1, num_trajectories=1, horizon=3, simulator="gymnasium"), actor,
                          backend="direct")
    ant = AntDirEnv(num_tasks=1, num_trajectories=1, horizon=3)     # terminates early: no transition()
    with pytest.raises(TypeError, match="sampler_backend=collector"):
        TrajectorySampler(ant, make_gaussian_policy(obs_dim=105, action_dim=8, hidden=8, seed=0), backend="direct")
