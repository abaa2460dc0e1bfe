"""``sampler_backend=auto`` (the default): the direct loop where the env steps directly and the policy is the
library's own, TorchRL's Collector for everything else (:func:`memrl_trl.adaptation.sampling.choose_backend`)."""

import logging

import pytest
from torch import nn
from torchrl.envs import RewardScaling, TransformedEnv

from memrl_trl.adaptation import TrajectorySampler
from memrl_trl.adaptation.sampling import choose_backend
from memrl_trl.build import build
from memrl_trl.envs import GridNavigationEnv, PointNavigationEnv
from memrl_trl.modules import make_actor, make_gaussian_policy, make_policy, make_tabular_policy
from tests.helpers import TINY, compose_cfg


def _grid():
    return GridNavigationEnv(num_tasks=2, num_trajectories=2, horizon=4, seed=0)


def _point():
    return PointNavigationEnv(num_tasks=2, num_trajectories=2, horizon=4, seed=0)


@pytest.mark.parametrize(("make_env", "make_policy_"), [
    (_grid, lambda: make_policy(hidden=8)),
    (_grid, lambda: make_tabular_policy()),
    (_point, lambda: make_gaussian_policy(obs_dim=2, action_dim=2, hidden=8)),
], ids=["grid-mlp", "grid-tabular", "point-gaussian"])
def test_the_librarys_own_policy_on_a_direct_env_runs_direct(make_env, make_policy_):
    env, policy = make_env(), make_policy_()
    assert choose_backend(env, policy)[0] == "direct"
    sampler = TrajectorySampler(env, policy, backend="auto")
    assert sampler.backend == "direct" and sampler.collector is None
    assert sampler.sample().batch_size == (2, 2, 4)


def test_a_users_network_or_a_transformed_env_goes_to_the_collector():
    user = make_actor(nn.Sequential(nn.Linear(2, 8), nn.Tanh(), nn.Linear(8, 5)))     # TaskVmap around the user's
    backend, why = choose_backend(_grid(), user)
    assert backend == "collector" and "Sequential" in why
    transformed = TransformedEnv(_grid(), RewardScaling(loc=0.0, scale=2.0))
    backend, why = choose_backend(transformed, make_policy(hidden=8))
    assert backend == "collector" and "RewardScaling" in why
    sampler = TrajectorySampler(_grid(), user, backend="auto")
    assert sampler.backend == "collector" and sampler.collector is not None
    assert sampler.sample().batch_size == (2, 2, 4)
    sampler.close()


def test_auto_is_the_default_and_the_choice_is_logged_once(caplog):
    cfg = compose_cfg(TINY)
    assert cfg.sampler_backend == "auto"
    with caplog.at_level(logging.INFO, logger="memrl_trl.build"):
        parts = build(cfg)
    parts.close()
    chosen = [r.getMessage() for r in caplog.records if "sampler_backend=auto" in r.getMessage()]
    assert len(chosen) == 1 and chosen[0].startswith("sampler_backend=auto: direct ("), chosen
    assert parts.train_trajectories.backend == "direct"
