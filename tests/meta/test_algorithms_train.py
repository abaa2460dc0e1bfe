"""Every algorithm runs through `python train.py algo=X` and writes the run contract; exact=true too."""

import json
import math
import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from memrl_trl import trainer
from memrl_trl.exact import ExactOracle
from tests.helpers import ROOT, TINY, compose_cfg, optimal_return_by_hand

ALGOS = ["memrl", "maml", "fomaml", "reptile", "multitask"]
CONTRACT_TASK_KEYS = {"goal", "optimal_return", "meta_return", "adapted_return", "normalized_adapted_return"}


def _check_contract(summary, algo, cfg, iterations=3):
    assert {"algo", "iterations", "wall_time_s", "seed", "tasks", "normalized_adapted_return_mean",
            "normalized_meta_return_mean"} <= set(summary)
    assert summary["algo"] == algo and summary["iterations"] == iterations
    assert len(summary["tasks"]) == 3
    for task in summary["tasks"]:
        assert CONTRACT_TASK_KEYS <= set(task)
        j_star = optimal_return_by_hand(task["goal"], cfg)
        assert task["optimal_return"] == pytest.approx(j_star, rel=1e-5)
        assert 0 < task["adapted_return"] <= j_star
        assert task["normalized_adapted_return"] == pytest.approx(task["adapted_return"] / j_star, rel=1e-5)
        assert task["normalized_meta_return"] == pytest.approx(task["meta_return"] / j_star, rel=1e-5)


@pytest.mark.slow
def test_train_py_runs_every_algorithm(tmp_path):
    """One `train.py -m algo=...` sweep over every algorithm (one interpreter start instead of five)."""
    proc = subprocess.run([sys.executable, "train.py", "-m", f"algo={','.join(ALGOS)}", *TINY, "logger=none",
                           f"hydra.sweep.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    seen = []
    for run in sorted(tmp_path.glob("*/summary.json")):
        cfg = OmegaConf.load(run.parent / ".hydra" / "config.yaml")
        summary = json.loads(run.read_text())
        _check_contract(summary, summary["algo"], cfg)
        # a multirun over a group: each job runs its option's own values (conf/algo/<algo>.yaml), not the preset's
        option = OmegaConf.load(ROOT / "conf" / "algo" / f"{summary['algo']}.yaml")
        assert all(cfg.algo[k] == option[k] for k in option if k != "gamma"), summary["algo"]
        seen.append(summary["algo"])
    assert sorted(seen) == sorted(ALGOS)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["maml", "memrl"])
def test_exact_oracle_runs_are_deterministic_given_the_seed(tmp_path, algo):
    cfg = compose_cfg([f"algo={algo}", "exact=true", *TINY, "logger=none"])
    parts = trainer.build(cfg)
    assert isinstance(parts.train_sampler, ExactOracle) and isinstance(parts.eval_sampler, ExactOracle)
    a = trainer.train(cfg, tmp_path / "a")
    b = trainer.train(cfg, tmp_path / "b")
    _check_contract(a, algo, cfg)
    # With exact gradients the training is deterministic: sampling only enters the sampled diagnostics.
    assert [t["adapted_return"] for t in a["tasks"]] == [t["adapted_return"] for t in b["tasks"]]
    assert [t["meta_return"] for t in a["tasks"]] == [t["meta_return"] for t in b["tasks"]]


def test_maml_with_an_inner_optimizer_fails_with_the_fix(tmp_path):
    with pytest.raises(ValueError, match="inner=sgd"):
        trainer.build(compose_cfg(["algo=maml", "inner=adam", *TINY]))


EVERY_ALGO = [*ALGOS, "maml_trpo"]
#: each preset at a size of seconds: one iteration, two tasks, two short trajectories, one inner step
ONE_STEP = ["iterations=1", "transitions=null", "eval_interval=1", "progress=false", "logger=none",
            "env.num_trajectories=2", "env.horizon=5", "policy.hidden=8", "inner.steps=1", "evaluator.repeats=1"]
PRESETS = {"none": [], "paper": [], "tuned": [], "plain_step": [], "tuned_sweep": [],
           "point_nav": ["tasks.num_eval_tasks=2", "algo.meta_batch_size=2"],
           "cheetah_vel": ["tasks.num_eval_tasks=2", "algo.meta_batch_size=2"],
           "cheetah_dir": ["algo.meta_batch_size=2"],
           "ml1_reach": ["tasks.num_eval_tasks=1", "algo.meta_batch_size=1"]}


@pytest.mark.slow
@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_algorithm_runs_under_every_preset(tmp_path, preset):
    """The sweep `-m algo=memrl,maml_trpo,maml,fomaml,reptile,multitask` on each preset: every job runs (MAML and
    MAML-TRPO get plain inner steps and no entropy bonus where a preset's inner solver is Adam, regime/tuned/)."""
    if preset == "ml1_reach":
        pytest.importorskip("metaworld")
    if preset.startswith("cheetah"):
        pytest.importorskip("mujoco")
    for algo in EVERY_ALGO:
        cfg = compose_cfg([f"experiment={preset}", f"algo={algo}", *ONE_STEP, *PRESETS[preset]])
        summary = trainer.train(cfg, tmp_path / algo)
        assert summary["algo"] == algo and summary["iterations"] == 1, algo
        assert math.isfinite(summary[summary["headline_metric"]]), algo
