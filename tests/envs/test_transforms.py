"""TorchRL transforms as config (``env.transforms``): the trainer wraps its training and evaluation envs in them, an
observation transform changes what the policy sees and never the dynamics (the families keep their state outside
``"observation"``), both sampler backends return the same transformed batches, the estimator reads the transformed
reward, and what the direct backend cannot reproduce it refuses by name rather than dropping."""

import importlib.util

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import (
    DoubleToFloat,
    InitTracker,
    ObservationNorm,
    RewardScaling,
    RewardSum,
    StepCounter,
    TransformedEnv,
)

from memrl_trl.adaptation import TrajectorySampler
from memrl_trl.build import _instantiate, build
from memrl_trl.envs import GridNavigationEnv, HalfCheetahVelEnv, PointNavigationEnv
from memrl_trl.envs.transforms import transformed_family_env
from memrl_trl.modules import make_gaussian_policy, make_policy, stack_params
from memrl_trl.validation import ConfigError
from tests.helpers import compose_cfg, replay_policy

LOC, SCALE = 0.25, 10.0          # ObservationNorm's affine map obs * SCALE + LOC (not standard_normal)
REWARD_SCALE = 2.0


def _node(target, **kwargs):
    """One transform config as a Hydra override list item: {_target_:torchrl.envs.X,k:v,...}."""
    items = [f"_target_:torchrl.envs.{target}"] + [f"{k}:{v}" for k, v in kwargs.items()]
    return "{" + ",".join(items) + "}"


def _override(*nodes):
    return f"+env.transforms=[{','.join(nodes)}]"


ALL_FIVE = _override(_node("StepCounter"), _node("RewardSum"), _node("DoubleToFloat"),
                     _node("ObservationNorm", loc=LOC, scale=SCALE, in_keys="[observation]"),
                     _node("RewardScaling", loc=0.0, scale=REWARD_SCALE))
#: the families cheap enough to build here, as configs of a small run (sampled evaluator: the exact model refuses
#: an observation transform, tested below)
FAMILY_CONFIGS = {
    "grid": ["evaluator=sampled", "env.num_trajectories=3", "env.horizon=5", "env.start=uniform"],
    "point_navigation": ["experiment=point_nav", "env.num_trajectories=3", "env.horizon=5"],
}


def _build(family, backend, *extra):
    return build(compose_cfg([*FAMILY_CONFIGS[family], f"sampler_backend={backend}", "algo.meta_batch_size=2",
                              *extra]))


# ---- the dynamics: no observation transform reaches them ------------------------------------------------------
def _grid():
    return GridNavigationEnv(num_tasks=2, num_trajectories=3, horizon=4, start="uniform",
                             goals=torch.tensor([[4, 4], [-4, 3]]), seed=0)


def _point():
    return PointNavigationEnv(num_tasks=2, num_trajectories=3, horizon=4, goals=torch.tensor([[0.3, -0.2], [0, 0.1]]))


def _cheetah():
    return HalfCheetahVelEnv(num_tasks=2, num_trajectories=1, horizon=4, seed=0,
                             tasks=TensorDict(velocity=torch.tensor([[0.5], [1.5]]), batch_size=[2]))


def _metaworld():
    from memrl_trl.envs.metaworld import MetaWorldML1Env

    return MetaWorldML1Env(num_tasks=1, num_trajectories=1, horizon=3, seed=0, tasks={"task_id": [0.0]})


needs_metaworld = pytest.mark.skipif(importlib.util.find_spec("metaworld") is None,
                                     reason='Meta-World is optional: pip install "memrl-trl[metaworld]"')
FAMILIES = {"grid": _grid, "point_navigation": _point, "half_cheetah_vel": _cheetah,
            "metaworld_ml1": pytest.param(_metaworld, marks=needs_metaworld)}


@pytest.mark.parametrize("make", FAMILIES.values(), ids=FAMILIES.keys())
def test_an_observation_transform_changes_what_the_policy_sees_not_the_dynamics(make):
    env = make()
    T = env.horizon + 2                      # on into a second episode: the reset goes through the transforms too
    actions = [env.action_spec.rand() for _ in range(T)]
    env.set_seed(3)
    plain = env.rollout(T, replay_policy(actions), break_when_any_done=False)
    wrapped = transformed_family_env(env, [DoubleToFloat(), ObservationNorm(loc=LOC, scale=SCALE,
                                                                            in_keys=["observation"])])
    env.set_seed(3)                          # the same reset draws (start cells, MuJoCo's reset noise)
    normed = wrapped.rollout(T, replay_policy(actions), break_when_any_done=False)
    for key in plain.keys(True, True):
        if "observation" in key:
            torch.testing.assert_close(normed[key], plain[key] * SCALE + LOC, msg=str(key))
        else:                                # positions, rewards, done flags, tasks: the bare env's
            torch.testing.assert_close(normed[key], plain[key], rtol=0, atol=0, msg=str(key))
    assert plain["next", "reward"].std() > 0


def test_the_audits_constant_action_moves_the_point_by_it_whatever_the_observation_scale():
    # the audit's case: ObservationNorm(scale=10) on the point had fed back into s' = s + a (x 0, 0.5, 5.5, 55.5)
    env = transformed_family_env(PointNavigationEnv(num_tasks=1, num_trajectories=1, horizon=5),
                                 [ObservationNorm(loc=0.0, scale=SCALE, in_keys=["observation"])])
    batch = env.rollout(5, lambda td: td.set("action", torch.full((1, 1, 2), 0.05)), break_when_any_done=False)
    x = batch["next", "position"][0, 0, :, 0]
    torch.testing.assert_close(x, 0.05 * torch.arange(1, 6, dtype=torch.float32))
    torch.testing.assert_close(batch["next", "observation"][0, 0, :, 0], SCALE * x)


# ---- through config, on both backends ---------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["collector", "direct"])
@pytest.mark.parametrize("family", sorted(FAMILY_CONFIGS))
def test_config_transforms_wrap_the_training_and_evaluation_envs_on_both_backends(family, backend):
    parts = _build(family, backend, ALL_FIVE)
    try:
        for env in (parts.train_env, parts.eval_env):
            assert isinstance(env, TransformedEnv)
            assert [type(t) for t in env.transform] == [StepCounter, RewardSum, DoubleToFloat, ObservationNorm,
                                                        RewardScaling]
        assert parts.train_env.transform is not parts.eval_env.transform      # one transform per env
        batch = parts.train_sampler.sample()
        base = parts.train_env.base_env
        nxt = batch["next"]
        for td in (batch, nxt):
            assert {"step_count", "episode_reward", "position", "observation"} <= set(td.keys())
            torch.testing.assert_close(td["observation"], td["position"] * SCALE + LOC)
        # the dynamics are the family's own: s' = transition(s, a) on the state key, reward scaled afterwards
        position, reward, _ = base.transition(batch["position"], batch["action"], batch["task", "goal"])
        torch.testing.assert_close(nxt["position"], position, rtol=0, atol=0)
        torch.testing.assert_close(nxt["reward"], REWARD_SCALE * reward)
        # StepCounter counts the episode's steps; RewardSum sums its rewards as the transforms before it leave them:
        # it precedes RewardScaling in the list, so the family's own rewards
        assert torch.equal(batch["step_count"], batch["elapsed_steps"])
        assert torch.equal(nxt["step_count"], nxt["elapsed_steps"])
        torch.testing.assert_close(nxt["episode_reward"], _episode_sums(reward, nxt["done"]))
        carried = torch.where(nxt["done"][..., :-1, :], 0.0, nxt["episode_reward"][..., :-1, :])  # 0 after a reset
        torch.testing.assert_close(batch["episode_reward"][..., 1:, :], carried)
        assert batch["episode_reward"][..., 0, :].eq(0).all()
        # the evaluation env's sampler applies them too
        assert "episode_reward" in parts.eval_sampler.sample().keys()
    finally:
        parts.close()


def _episode_sums(reward, done):
    """Each step's sum of its episode's rewards so far ``[..., H, 1]``, restarting after every done (by hand)."""
    sums, total = [], torch.zeros_like(reward[..., 0, :])
    for h in range(reward.shape[-2]):
        total = total + reward[..., h, :]
        sums.append(total)
        total = torch.where(done[..., h, :], 0.0, total)
    return torch.stack(sums, dim=-2)


def _batches(backend, family, tol=None, n=2):
    """Batches of a transformed env through one backend, with a task change between them."""
    torch.manual_seed(0)
    transforms = [StepCounter(), RewardScaling(loc=0.5, scale=REWARD_SCALE), RewardSum(), DoubleToFloat(),
                  ObservationNorm(loc=0.1, scale=3.0, in_keys=["observation"], standard_normal=True)]
    streams = None
    if family == "grid":
        goals = torch.tensor([[1, 1], [2, -3], [0, 4]])
        env = GridNavigationEnv(num_tasks=3, num_trajectories=4, horizon=6, start="uniform", goals=goals, seed=1)
        actor = make_policy(hidden=8, seed=0)
    elif family == "half_cheetah_vel":     # the simulator keeps the state; its direct step reads only the action
        from memrl_trl.streams import TaskStreams

        goals = torch.tensor([[0.5], [1.0], [1.5]])
        env = HalfCheetahVelEnv(num_tasks=3, num_trajectories=2, horizon=5, seed=1,
                                tasks=TensorDict(velocity=goals, batch_size=[3]))
        actor = make_gaussian_policy(obs_dim=17, action_dim=6, hidden=8, seed=0)
        streams = TaskStreams(seed=3, slots=3)
    else:
        goals = torch.tensor([[0.15, 0.0], [-0.1, 0.2], [0.0, -0.05]])
        env = PointNavigationEnv(num_tasks=3, num_trajectories=4, horizon=12, goal_tolerance=tol, goals=goals)
        actor = make_gaussian_policy(hidden=8, seed=0, init_std=0.3)
    sampler = TrajectorySampler(transformed_family_env(env, transforms), actor, backend=backend, streams=streams)
    theta = stack_params(TensorDict.from_module(actor).data, 3).apply(lambda p: p + 0.3 * torch.randn_like(p))
    field = "velocity" if family == "half_cheetah_vel" else "goal"
    out = []
    for k in range(n):
        if streams is not None:
            streams.begin(k, 1)
        if k == 1:
            sampler.set_tasks(TensorDict({field: goals.flip(0)}, batch_size=[3]))
        out.append(sampler.sample(theta))
    sampler.close()
    return out


@pytest.mark.parametrize(("family", "tol"), [("grid", None), ("point_navigation", None), ("point_navigation", 0.2),
                                            ("half_cheetah_vel", None)])
def test_the_direct_backend_applies_the_transforms_as_the_collector_does(family, tol):
    ended_early = 0
    for a, b in zip(_batches("collector", family, tol), _batches("direct", family, tol)):
        assert a.names == b.names
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        assert {"step_count", "episode_reward", ("next", "step_count"), ("next", "episode_reward")} \
            <= set(b.keys(True, True))
        for key in a.keys(True, True):
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            assert torch.equal(a[key], b[key]), key
        ended_early += int(b["next", "terminated"].any())
    if tol is not None:
        assert ended_early > 0     # episodes restarted mid-batch: the counters restart with them, in both


@pytest.mark.parametrize("backend", ["collector", "direct"])
def test_reward_scaling_doubles_the_estimators_returns_and_weights(backend):
    def returns(*extra):
        # the preset's estimator (the peers': a linear baseline, whose fit is linear in the rewards), with weights left
        # in reward units (normalize_advantages=true makes them scale-free, by design)
        cfg = compose_cfg([*FAMILY_CONFIGS["point_navigation"], f"sampler_backend={backend}",
                           "algo.meta_batch_size=2", "estimator.normalize_advantages=false", *extra])
        parts = build(cfg)
        try:
            estimator = _instantiate(cfg.estimator).loss(parts.policy)
            batch = parts.train_sampler.sample()
            reward, valid = estimator.rewards(batch)
            return estimator(batch)["return"], estimator.weights_of(batch, reward, valid), batch
        finally:
            parts.close()

    plain, plain_w, a = returns()
    scaled, scaled_w, b = returns(_override(_node("RewardScaling", loc=0.0, scale=REWARD_SCALE)))
    assert torch.equal(a["action"], b["action"])                 # the same trajectories: only the reward changed
    torch.testing.assert_close(scaled, REWARD_SCALE * plain)
    torch.testing.assert_close(scaled_w, REWARD_SCALE * plain_w)
    assert plain.abs().min() > 0


# ---- refusals: never a silent drop ------------------------------------------------------------------------------
@pytest.mark.parametrize(("transform", "named"), [
    (_node("InitTracker"), "InitTracker"),
    (_node("StepCounter", max_steps=3), "StepCounter"),
    (_node("ObservationNorm", loc=0.0, scale=2.0, in_keys="[observation]", out_keys="[normed]"), "ObservationNorm"),
])
def test_the_direct_backend_refuses_transforms_it_cannot_reproduce(transform, named):
    with pytest.raises(ValueError, match=rf"sampler_backend=direct cannot apply the env transform {named}.*"
                                         r"sampler_backend=collector"):
        _build("grid", "direct", _override(transform))
    parts = _build("grid", "collector", _override(transform))      # the collector runs any transform
    try:
        assert isinstance(parts.train_env.transform[0], (InitTracker, StepCounter, ObservationNorm))
        parts.train_sampler.sample()
    finally:
        parts.close()


def test_the_direct_backend_refuses_an_observation_norm_without_its_statistics():
    env = transformed_family_env(_grid(), [ObservationNorm(in_keys=["observation"])])
    with pytest.raises(ValueError, match="ObservationNorm .*loc and scale are not set.*sampler_backend=collector"):
        TrajectorySampler(env, make_policy(hidden=8, seed=0), backend="direct")


def test_the_exact_model_refuses_transforms_that_rewrite_the_observation_or_the_reward():
    norm = _override(_node("ObservationNorm", loc=0.0, scale=2.0, in_keys="[observation]"))
    with pytest.raises(ValueError, match=r"exact model .*rewrite \['observation'\] \(ObservationNorm\).*"
                                         "evaluator=sampled"):
        build(compose_cfg(["evaluator=exact", norm]))
    with pytest.raises(ValueError, match=r"rewrite \['reward'\] \(RewardScaling\)"):
        build(compose_cfg(["evaluator=sampled", "exact=true", _override(_node("RewardScaling", loc=0.0, scale=2.0))]))
    parts = build(compose_cfg(["evaluator=exact", _override(_node("StepCounter"), _node("RewardSum"))]))
    try:                                     # transforms that only add keys leave the exact model as it is
        assert isinstance(parts.eval_env, TransformedEnv)
        assert parts.evaluator.tabular is not None
    finally:
        parts.close()


def test_env_transforms_must_be_a_list_of_transform_configs():
    with pytest.raises(ConfigError, match="env.transforms must be a list of TorchRL transform configs"):
        build(compose_cfg(["+env.transforms={_target_:torchrl.envs.StepCounter}"]))
    with pytest.raises(ConfigError, match="each with a _target_"):
        build(compose_cfg(["+env.transforms=[StepCounter]"]))


def test_no_transforms_builds_the_bare_family_env():
    parts = build(compose_cfg(["+env.transforms=[]"]))
    try:
        assert not isinstance(parts.train_env, TransformedEnv) and isinstance(parts.train_env, GridNavigationEnv)
    finally:
        parts.close()



def test_the_usage_docs_example_builds_on_the_direct_backend():
    import re

    from omegaconf import OmegaConf, open_dict

    from tests.helpers import ROOT

    section = (ROOT / "docs" / "usage.md").read_text().split("### Transforms", 1)[1]
    example = OmegaConf.create(re.search(r"```yaml\n(.*?)```", section, re.S).group(1))
    cfg = compose_cfg([*FAMILY_CONFIGS["grid"], "sampler_backend=direct", "algo.meta_batch_size=2"])
    with open_dict(cfg):
        cfg.env.transforms = example.transforms
    parts = build(cfg)
    try:
        assert [type(t) for t in parts.train_env.transform] == [StepCounter, RewardSum, ObservationNorm, RewardScaling]
        batch = parts.train_sampler.sample()
        torch.testing.assert_close(batch["observation"], 10.0 * batch["position"])
    finally:
        parts.close()


@pytest.mark.parametrize("backend", ["collector", "direct"])
def test_a_run_with_transforms_trains_and_checkpoints_its_envs_generators(tmp_path, backend):
    import math

    from memrl_trl import trainer
    from memrl_trl.envs.family import SupportsFigures, random_generators
    from tests.helpers import TINY

    cfg = compose_cfg([*TINY, "evaluator=sampled", f"sampler_backend={backend}", ALL_FIVE])
    summary = trainer.train(cfg, tmp_path)
    assert math.isfinite(summary[summary["headline_metric"]])
    assert (tmp_path / "checkpoints" / "last.pt").exists()
    parts = build(cfg)
    try:       # the family's own generator (the uniform start) is what a checkpoint saves and a resume restores
        assert random_generators(parts.train_env) == [parts.train_env.base_env.rng]
        assert isinstance(parts.eval_env, SupportsFigures)
    finally:
        parts.close()
