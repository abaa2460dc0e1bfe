"""Every meta-algorithm runs on every task family through train(cfg), at tiny sizes: the paper's grid (exact
evaluation), 2-D point navigation (Gaussian MLP, sampled evaluation), the MuJoCo locomotion families
(HalfCheetah-Vel, HalfCheetah-Dir, Ant-Dir with its early termination; TorchRL's Collector over one gymnasium
vector env), Meta-World's ML1 (with success rates) and a user's own env outside the package
(examples/velocity_env.py: early termination, a plain nn.Module actor)."""

import json
import math

import pytest

from memrl_trl import trainer
from tests.helpers import ROOT, compose_cfg

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow

ALGOS = ["memrl", "maml", "fomaml", "reptile", "multitask"]
SMALL = ["iterations=2", "eval_interval=2", "checkpoint_interval=1", "progress=false", "logger=none",
         "evaluator.repeats=2", "inner.steps=2"]
FAMILIES = {
    "grid": ["env.num_trajectories=3", "env.horizon=6", "policy.hidden=8"],
    "point_nav": ["experiment=point_nav", "transitions=null",
                  "algo.meta_batch_size=3", "env.num_trajectories=4", "env.horizon=8",
                  "tasks.num_eval_tasks=3", "policy.hidden=8", "evaluator.episodes=4", "inner.steps=2"],
    "cheetah_vel": ["experiment=cheetah_vel", "transitions=null",
                    "algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=8",
                    "tasks.num_eval_tasks=2", "policy.hidden=8", "evaluator.episodes=2"],
    "cheetah_dir": ["experiment=cheetah_dir", "env.num_trajectories=2", "env.horizon=8", "policy.hidden=8",
                    "evaluator.episodes=2"],
    # Ant's healthy range made narrow, so that episodes end early (the estimator masks the steps after)
    "ant_dir": ["env=ant_dir", "tasks=direction", "policy=gaussian_mlp", "evaluator=sampled",
                "sampler_backend=collector", "algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=8",
                "policy.hidden=8", "+env.healthy_z_range=[0.2,0.75]", "estimator.normalize_advantages=true"],
    # Meta-World's rewards (up to 10 a step) need unit-free steps, as experiment=ml1_reach sets: without them MAML's
    # default step sizes diverge for most seeds (they did before the task streams too, for seeds 1-3)
    "metaworld_ml1": ["env=metaworld_ml1", "tasks=metaworld_ml1", "policy=gaussian_mlp", "evaluator=sampled",
                      "sampler_backend=collector", "algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=8",
                      "tasks.num_eval_tasks=2", "policy.hidden=8", "evaluator.episodes=2",
                      "estimator.normalize_advantages=true"],
    "user_env": [f"hydra.searchpath=[file://{ROOT / 'examples' / 'conf'}]", "env=velocity", "tasks=velocity",
                 "policy=plain_gaussian", "evaluator=sampled", "algo.meta_batch_size=3", "env.num_trajectories=4",
                 "env.horizon=10", "tasks.num_eval_tasks=2"],
}


@pytest.mark.parametrize("family", sorted(FAMILIES))
@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithm_runs_on_every_family(tmp_path, algo, family):
    cfg = compose_cfg([*SMALL, f"algo={algo}", *FAMILIES[family]])
    summary = trainer.train(cfg, tmp_path)
    headline = summary[summary["headline_metric"]]
    assert math.isfinite(headline) and summary["iterations"] == 2 and summary["algo"] == algo
    history = json.loads((tmp_path / "eval_history.json").read_text())
    assert [h["iteration"] for h in history] == [0, 2]
    assert len(history[-1]["curve"]["k"]) == 3                        # the return against k = 0, 1, 2
    assert (tmp_path / "figures" / "adaptation.png").exists() and (tmp_path / "figures" / "learning_curve.png").exists()
    if family == "grid":
        assert summary["evaluator"] == "exact" and (tmp_path / "figures" / "navigation.png").exists()
    else:
        assert summary["evaluator"] == "sampled" and "normalized_adapted_return_mean" not in summary
        lo, hi = summary["sampled_adapted_return_mean_ci95"]
        assert lo <= summary["sampled_adapted_return_mean"] <= hi
    if family == "point_nav":
        assert (tmp_path / "figures" / "trajectories.png").exists()
    if family == "metaworld_ml1":
        assert 0 <= summary["sampled_adapted_success_mean"] <= 1


@pytest.mark.parametrize("overrides, match", [
    (["experiment=point_nav", "policy=mlp"], r"policy\.num_actions is \?\?\?.*continuous.*policy=gaussian_mlp"),
    (["policy=gaussian_mlp"], r"policy\.action_dim is \?\?\?.*discrete.*policy=mlp"),
    (["experiment=point_nav", "evaluator=exact"], r"evaluator=exact needs a tabular task family.*evaluator=sampled"),
    (["experiment=point_nav", "exact=true"], r"exact=true needs a tabular task family"),
    (["tasks=point_navigation"], r"tasks \(the box's low and high\)\.goal.*integer grid cells|integer grid cells"),
    (["algo.meta_batch_size=4"], r"meta_batch_size=4 exceeds the 3 training tasks"),
])
def test_components_that_do_not_fit_the_family_are_refused_before_anything_runs(tmp_path, overrides, match):
    with pytest.raises(ValueError, match=match):
        trainer.build(compose_cfg(overrides))
