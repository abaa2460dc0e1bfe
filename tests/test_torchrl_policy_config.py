"""``policy=`` a TorchRL actor from config: conf/policy/torchrl_actor.yaml is TorchRL's own ProbabilisticActor
example (MLP -> NormalParamExtractor -> TanhNormal), conf/policy/torchrl_categorical.yaml its discrete twin. Their
sizes come from the env through ``${env_spec:...}`` at any depth, no ``_convert_`` is needed, they train and are
evaluated (the run's evaluator and ``memrl_trl.evaluate``), and an actor the library cannot adapt is refused with
exit code 2 before training starts."""

from __future__ import annotations

import logging

import pytest
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from memrl_trl import cli, trainer
from memrl_trl.evaluate import evaluate_run
from memrl_trl.modules import TaskVmap
from tests.helpers import TINY, compose_cfg

#: experiment=point_nav at a size of seconds (the preset's policy.init belongs to its Gaussian MLP: dropped)
POINT_NAV = ["experiment=point_nav", "transitions=null", "iterations=2", "eval_interval=1", "checkpoint_interval=1",
             "progress=false", "logger=none", "env.num_trajectories=3", "env.horizon=6", "inner.steps=1",
             "algo.meta_batch_size=2", "evaluator.repeats=1", "evaluator.episodes=2", "tasks.num_eval_tasks=3",
             "~policy.init"]
GRID = [*(o for o in TINY if not o.startswith("policy.")), "iterations=2", "logger=none"]
NORMALS = {
    "TanhNormal": [],
    "IndependentNormal": ["policy.distribution_class.path=torchrl.modules.IndependentNormal",
                          "~policy.distribution_kwargs"],
    "Normal": ["policy.distribution_class.path=torch.distributions.Normal", "~policy.distribution_kwargs"],
}


def _train_and_evaluate(overrides, out):
    summary = trainer.train(compose_cfg(overrides), out)
    assert summary["headline_metric"] in summary
    res = evaluate_run(out, ["eval.max_steps=1", "eval.repeats=1", f"eval.out={out / 'eval'}"])
    assert len(res["steps"]) == 2
    return summary, res


def test_the_docs_actors_sizes_come_from_the_env_at_any_depth():
    policy = OmegaConf.to_container(compose_cfg(["env=point_navigation", "policy=torchrl_actor"]).policy,
                                    resolve=True)
    first, _, last, _ = policy["module"]["module"]["_args_"]
    assert (first["in_features"], last["out_features"]) == (2, 4)             # obs_dim, 2 x action_dim
    assert policy["distribution_kwargs"]["low"] == pytest.approx([-0.1, -0.1])
    grid = OmegaConf.to_container(compose_cfg(["policy=torchrl_categorical"]).policy, resolve=True)
    assert grid["module"]["module"]["_args_"][-1]["out_features"] == 5         # the grid's num_actions


def test_env_spec_outside_a_build_reads_the_transformed_env():
    """A resolved copy of a run config (the trainer's record) builds the env as the run does, transforms included
    (the transforms key is not a keyword of the family's constructor)."""
    cfg = compose_cfg(["env=point_navigation", "policy=torchrl_actor",
                       "+env.transforms=[{_target_: torchrl.envs.DoubleToFloat},"
                       "{_target_: torchrl.envs.StepCounter}]"])
    policy = OmegaConf.to_container(cfg.policy, resolve=True)
    assert policy["module"]["module"]["_args_"][0]["in_features"] == 2


def test_an_unknown_or_wrong_kind_of_env_spec_says_what_there_is():
    from omegaconf.errors import InterpolationResolutionError

    first = "policy.module.module._args_.0.in_features"
    cfg = compose_cfg(["policy=torchrl_categorical", f"{first}=${{env_spec:nope}}"])
    with pytest.raises(InterpolationResolutionError, match="no such env fact; known: obs_dim"):
        OmegaConf.to_container(cfg.policy, resolve=True)
    cfg = compose_cfg(["policy=torchrl_categorical", f"{first}=${{env_spec:action_dim}}"])
    with pytest.raises(InterpolationResolutionError, match="this env's actions are discrete"):
        OmegaConf.to_container(cfg.policy, resolve=True)


@pytest.mark.parametrize("variant", sorted(NORMALS))
def test_torchrl_docs_actor_trains_and_evaluates_on_point_nav(tmp_path, variant):
    summary, res = _train_and_evaluate([*POINT_NAV, "policy=torchrl_actor", *NORMALS[variant]], tmp_path)
    assert len(res["goals"]) == 3 and "sampled_undiscounted_return_mean" in res


@pytest.mark.parametrize("cls", ["torch.distributions.Categorical", "torchrl.modules.OneHotCategorical"])
def test_torchrl_categorical_actor_trains_and_evaluates_on_the_grid(tmp_path, cls):
    summary, res = _train_and_evaluate([*GRID, "policy=torchrl_categorical", f"policy.distribution_class.path={cls}"],
                                       tmp_path)
    assert 0 < res["normalized_return_mean"][0] <= 1                         # the exact evaluator scored it
    parts = trainer.build(compose_cfg([*GRID, "policy=torchrl_categorical"]))
    parts.close()
    assert isinstance(parts.policy.module[0].module, TaskVmap)


@pytest.mark.parametrize(("overrides", "problem"), [
    (["policy._target_=torchrl.modules.Actor", "~policy.in_keys", "~policy.out_keys", "~policy.distribution_class"],
     "policy: Actor is not a ProbabilisticActor"),
    (["policy.in_keys=[loc,scale]"], "policy: the actor reads ['loc', 'scale']"),
    (["policy._target_=torch.nn.Linear"], "policy: torch.nn.Linear could not be built"),
], ids=["deterministic", "wrong-out-keys", "not-an-actor"])
def test_a_policy_the_library_cannot_adapt_exits_2_before_training(tmp_path, capfd, overrides, problem):
    GlobalHydra.instance().clear()
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    run_dir = tmp_path / "run"
    try:
        with pytest.raises(SystemExit) as err:
            cli.main([*GRID, "policy=torchrl_categorical", *overrides, f"hydra.run.dir={run_dir}"])
    finally:                 # Hydra configured logging for the job: put the root logger back
        GlobalHydra.instance().clear()
        for h in list(root.handlers):
            if h not in handlers:
                root.removeHandler(h)
        root.setLevel(level)
    assert err.value.code == cli.EXIT_REFUSED
    # a refused command writes nothing into the run dir (train.log included): the paragraph is on the console
    out = capfd.readouterr()
    errors = [line for line in (out.out + out.err).splitlines() if "[ERROR]" in line]
    assert len(errors) == 1 and f"[ERROR] - {problem}" in errors[0], errors      # one paragraph
    assert not (run_dir / "checkpoints").exists()
