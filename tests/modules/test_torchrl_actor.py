"""Any TorchRL ProbabilisticActor as the policy: adapted to task-stacked parameters, or refused with what is needed.

A user's ``nn.Linear`` under a ``ProbabilisticActor`` fails on the stacked parameters ``[B]`` the library swaps in
(``t() expects a tensor with <= 2 dimensions``); :func:`~memrl_trl.modules.torchrl_actor.adapt_actor` wraps such
networks in ``TaskVmap``, after which task i's parameters act on row i exactly as one task's actor would.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import Actor, IndependentNormal, OneHotCategorical, ProbabilisticActor, TanhNormal

from memrl_trl.envs import GridNavigationEnv, PointNavigationEnv
from memrl_trl.modules import InverseCDFCategorical, TaskVmap, stack_params
from memrl_trl.modules.distributions import StreamNormal
from memrl_trl.modules.torchrl_actor import NEEDS, adapt_actor


def _grid():
    return GridNavigationEnv(num_tasks=3, num_trajectories=2, horizon=4, seed=0)


def _point():
    return PointNavigationEnv(num_tasks=3, num_trajectories=2, horizon=4, seed=0)


def _docs_actor(distribution_class=TanhNormal, **kwargs):
    """TorchRL's ProbabilisticActor example: MLP -> NormalParamExtractor -> loc, scale."""
    net = nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 4), NormalParamExtractor())
    return ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
                              in_keys=["loc", "scale"], distribution_class=distribution_class, **kwargs)


def _categorical_actor(distribution_class=torch.distributions.Categorical):
    net = nn.Sequential(nn.Linear(2, 16), nn.Tanh(), nn.Linear(16, 5))
    return ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
                              in_keys=["logits"], distribution_class=distribution_class)


def _stacked_log_probs(actor, env):
    """Per-task log-probs of a batch under stacked θ [B] (what the estimator computes) and task by task."""
    torch.manual_seed(0)
    td = env.reset()
    B = env.batch_size[0]
    theta = stack_params(TensorDict.from_module(actor), B).apply(lambda p: p + 0.3 * torch.randn_like(p))
    with torch.no_grad():
        action = actor.get_dist(td).sample()
    td["action"] = action
    with theta.to_module(actor, preserve_module_state=False):
        stacked = actor.get_dist(td).log_prob(action)
    loop = []
    for i in range(B):
        with theta[i].to_module(actor, preserve_module_state=False):
            loop.append(actor.get_dist(td[i]).log_prob(action[i]))
    return stacked, torch.stack(loop)


def test_a_raw_torchrl_actor_fails_on_stacked_parameters_and_the_adapted_one_runs_them_per_task():
    env = _point()
    raw = _docs_actor(distribution_kwargs={"low": -0.1, "high": 0.1})
    with pytest.raises(RuntimeError, match=r"t\(\) expects a tensor with <= 2 dimensions"):
        _stacked_log_probs(raw, env)
    actor = adapt_actor(raw, env)
    assert isinstance(actor.module[0].module, TaskVmap)
    stacked, loop = _stacked_log_probs(actor, env)
    assert stacked.shape == env.batch_size
    torch.testing.assert_close(stacked, loop)


@pytest.mark.parametrize("cls", [TanhNormal, IndependentNormal, torch.distributions.Normal])
def test_continuous_distributions_give_one_log_prob_per_sub_env(cls):
    env = _point()
    kwargs = {"distribution_kwargs": {"low": [-0.1, -0.1], "high": [0.1, 0.1]}} if cls is TanhNormal else {}
    actor = adapt_actor(_docs_actor(cls, **kwargs), env)          # list bounds (from a config) become tensors
    prob = actor.module[-1]
    if cls is TanhNormal:
        assert isinstance(prob.distribution_kwargs["low"], torch.Tensor)
    if cls is torch.distributions.Normal:                        # per-dim log-density: summed over the action dim
        assert prob.distribution_class is StreamNormal
    stacked, loop = _stacked_log_probs(actor, env)
    assert stacked.shape == env.batch_size
    torch.testing.assert_close(stacked, loop)


@pytest.mark.parametrize("cls", [torch.distributions.Categorical, OneHotCategorical])
def test_discrete_distributions_on_the_grid_sample_index_actions(cls):
    env = _grid()
    actor = adapt_actor(_categorical_actor(cls), env)
    if cls is OneHotCategorical:                                  # the grid takes indices: the same π, as indices
        assert actor.module[-1].distribution_class is InverseCDFCategorical
    stacked, loop = _stacked_log_probs(actor, env)
    torch.testing.assert_close(stacked, loop)
    td = env.reset()
    env.step(actor(td))                                           # the env accepts the actions


def test_a_tensordict_sequential_network_is_adapted_module_by_module():
    env = _point()
    body = TensorDictModule(nn.Sequential(nn.Linear(2, 8), nn.Tanh()), in_keys=["observation"], out_keys=["h"])
    head = TensorDictModule(nn.Sequential(nn.Linear(8, 4), NormalParamExtractor()), in_keys=["h"],
                            out_keys=["loc", "scale"])
    actor = adapt_actor(ProbabilisticActor(TensorDictSequential(body, head), in_keys=["loc", "scale"],
                                           distribution_class=IndependentNormal), env)
    assert sum(isinstance(m, TaskVmap) for m in actor.modules()) == 2
    stacked, loop = _stacked_log_probs(actor, env)
    torch.testing.assert_close(stacked, loop)


@pytest.mark.parametrize(("make", "problem"), [
    (lambda: Actor(nn.Linear(2, 2), in_keys=["observation"]), "Actor is not a ProbabilisticActor (a deterministic"),
    (lambda: nn.Linear(2, 2), "Linear is not a ProbabilisticActor"),
    (lambda: ProbabilisticActor(TensorDictModule(NormalParamExtractor(), in_keys=["observation"],
                                                 out_keys=["loc", "scale"]),
                                in_keys=["loc", "scale"], distribution_class=IndependentNormal),
     "the ProbabilisticActor has no learnable parameters"),
    (lambda: ProbabilisticActor(TensorDictModule(nn.Linear(2, 4), in_keys=["observation"], out_keys=["params"]),
                                in_keys=["loc", "scale"], distribution_class=IndependentNormal),
     "the actor reads ['loc', 'scale'], which neither the env"),
    (lambda: ProbabilisticActor(TensorDictModule(nn.Sequential(nn.Linear(2, 6), NormalParamExtractor()),
                                                 in_keys=["observation"], out_keys=["loc", "scale"]),
                                in_keys=["loc", "scale"], distribution_class=IndependentNormal),
     "its action has shape (3, 2, 3) where PointNavigationEnv takes (3, 2, 2)"),
], ids=["deterministic", "not-an-actor", "no-parameters", "wrong-out-keys", "wrong-size"])
def test_a_policy_that_cannot_be_adapted_is_refused_with_what_is_needed(make, problem):
    with pytest.raises(ValueError) as err:
        adapt_actor(make(), _point())
    assert str(err.value).startswith(f"policy: {problem}") and str(err.value).endswith(NEEDS)


def test_the_librarys_own_actors_pass_unchanged():
    from memrl_trl.modules import make_gaussian_policy, make_policy

    for actor, env in ((make_policy(hidden=8), _grid()), (make_gaussian_policy(2, 2, hidden=8), _point())):
        before = {k: type(m) for k, m in actor.named_modules()}
        assert adapt_actor(actor, env) is actor
        assert {k: type(m) for k, m in actor.named_modules()} == before


def test_the_probe_does_not_move_the_global_generator():
    """Adapting samples once on the env's observations; the run's random stream must not see that draw."""
    actor, env = _docs_actor(distribution_kwargs={"low": -0.1, "high": 0.1}), _point()
    torch.manual_seed(0)
    want = torch.rand(3)
    torch.manual_seed(0)
    adapt_actor(actor, env)
    assert torch.equal(torch.rand(3), want)
