import json
import subprocess
import sys

import pytest
import torch
from omegaconf import OmegaConf

from memrl_trl import trainer
from memrl_trl.checkpoint import load_checkpoint
from memrl_trl.meta import MEMRL
from tests.helpers import ROOT, TINY, compose_cfg, optimal_return_by_hand, without_wall_times

CONTRACT_TASK_KEYS = {"goal", "optimal_return", "meta_return", "adapted_return", "normalized_adapted_return"}


def _check_summary(summary, iterations, cfg):
    assert {"algo", "iterations", "wall_time_s", "seed", "tasks", "normalized_adapted_return_mean",
            "normalized_meta_return_mean"} <= set(summary)
    assert summary["iterations"] == iterations and len(summary["tasks"]) == 3
    for task in summary["tasks"]:
        assert CONTRACT_TASK_KEYS <= set(task)
        j_star = optimal_return_by_hand(task["goal"], cfg)
        assert task["optimal_return"] == pytest.approx(j_star, rel=1e-5)
        assert 0 < task["adapted_return"] <= j_star
        assert task["normalized_adapted_return"] == pytest.approx(task["adapted_return"] / j_star, rel=1e-5)


@pytest.mark.slow
def test_train_py_writes_the_run_contract(tmp_path):
    run = tmp_path / "run"
    subprocess.run([sys.executable, "train.py", *TINY, f"hydra.run.dir={run}"], cwd=ROOT, check=True,
                   capture_output=True, timeout=300)
    summary = json.loads((run / "summary.json").read_text())
    _check_summary(summary, 3, OmegaConf.load(run / ".hydra" / "config.yaml"))
    assert summary["algo"] == "memrl"
    rows = (run / "metrics" / "scalars" / "train" / "adapted_return.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3]
    evals = (run / "metrics" / "scalars" / "eval" / "normalized_adapted_return.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in evals] == [0, 2, 3]
    assert (run / "metrics" / "scalars" / "time" / "iter_ms.csv").exists()
    for fig in ("navigation.png", "reward_curves.png"):
        assert (run / "figures" / fig).read_bytes()[:4] == b"\x89PNG"
    assert load_checkpoint(run / "checkpoints" / "last.pt")["iteration"] == 3


@pytest.mark.parametrize("command", [
    ["experiment=point_nav", "transitions=null"],
    ["--config-dir", "examples/conf", "experiment=none", "env=velocity", "tasks=velocity", "policy=plain_gaussian",
     "evaluator=sampled"],
], ids=["point_nav", "user_env_and_plain_module_actor"])
@pytest.mark.slow
def test_train_py_runs_other_families_with_config_only(tmp_path, command):
    """The documented commands (README, docs/task_families.md), shrunk: summary, figures and checkpoint."""
    run = tmp_path / "run"
    small = ["iterations=2", "eval_interval=2", "progress=false", "algo.meta_batch_size=3", "env.num_trajectories=4",
             "env.horizon=8", "tasks.num_eval_tasks=2", "inner.steps=2", "evaluator.repeats=2"]
    subprocess.run([sys.executable, "train.py", *command, *small, f"hydra.run.dir={run}"], cwd=ROOT, check=True,
                   capture_output=True, timeout=300)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["evaluator"] == "sampled" and summary["headline_metric"] == "sampled_adapted_return_mean"
    assert len(summary["tasks"]) == 2 and "normalized_adapted_return_mean" not in summary
    for fig in ("adaptation.png", "learning_curve.png"):
        assert (run / "figures" / fig).read_bytes()[:4] == b"\x89PNG"
    assert load_checkpoint(run / "checkpoints" / "last.pt")["iteration"] == 2
    evals = (run / "metrics" / "scalars" / "eval" / "sampled_adapted_return.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in evals] == [0, 2]


@pytest.mark.slow
def test_multirun_sweeps_a_value(tmp_path):
    subprocess.run([sys.executable, "train.py", "-m", *TINY, "iterations=1", "algo.lam=0.5,1",
                    f"hydra.sweep.dir={tmp_path}"], cwd=ROOT, check=True, capture_output=True, timeout=300)
    runs = sorted(tmp_path.glob("*/summary.json"))
    assert len(runs) == 2
    lams = sorted(OmegaConf.load(r.parent / ".hydra" / "config.yaml").algo.lam for r in runs)
    assert lams == [0.5, 1.0]


def _summary_without_time(summary):
    return without_wall_times(summary)


@pytest.mark.slow
def test_same_seed_same_run_and_other_seed_differs(tmp_path):
    a = trainer.train(compose_cfg(TINY), tmp_path / "a")
    b = trainer.train(compose_cfg(TINY), tmp_path / "b")
    c = trainer.train(compose_cfg([*TINY, "seed=1"]), tmp_path / "c")
    assert _summary_without_time(a) == _summary_without_time(b)
    assert _summary_without_time(a)["tasks"] != _summary_without_time(c)["tasks"]


#: a tiny 2-D navigation run: Gaussian MLP, the preset's Adam meta-optimizer, the sampled evaluator, direct sampler
POINT_TINY = ["experiment=point_nav", "transitions=null",
              "algo.meta_batch_size=3", "env.num_trajectories=4", "env.horizon=8",
              "tasks.num_eval_tasks=3", "policy.hidden=8", "evaluator.episodes=4", "progress=false", "eval_interval=2",
              "iterations=5", "checkpoint_interval=2", "inner.steps=2"]


#: tiny MuJoCo runs: their sub-envs' reset noise comes from the checkpointed env.rng (Ant-Dir: with early
#: terminations and partial resets)
MUJOCO_TINY = ["algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=12", "policy.hidden=8",
               "evaluator.repeats=1", "evaluator.episodes=2", "inner.steps=2", "progress=false", "eval_interval=2",
               "iterations=5", "checkpoint_interval=2"]
RESUME_FAMILIES = {
    "grid": [*TINY, "iterations=5", "checkpoint_interval=2", "inner=adam", "inner.steps=2",
             "+algo.meta_optimizer._target_=torch.optim.Adam", "+algo.meta_optimizer._partial_=true"],
    "point_nav": POINT_TINY,
    # step 8 with a decaying α: α_t is a function of (t, T), so a resumed run takes the same steps
    "grid_alpha_schedule": [*TINY, "iterations=5", "checkpoint_interval=2", "algo.alpha_final=0.02",
                            "algo.alpha_decay_start=0.2"],
    "cheetah_vel": ["experiment=cheetah_vel", "transitions=null", "tasks.num_eval_tasks=2", *MUJOCO_TINY],
    "ant_dir": ["env=ant_dir", "tasks=direction", "policy=gaussian_mlp", "evaluator=sampled",
                "sampler_backend=collector", "+env.healthy_z_range=[0.2,0.75]",
                "+algo.meta_optimizer._target_=torch.optim.Adam", "+algo.meta_optimizer._partial_=true", *MUJOCO_TINY],
}


@pytest.mark.slow
@pytest.mark.parametrize("family", sorted(RESUME_FAMILIES))
def test_resume_after_interrupt_equals_uninterrupted(tmp_path, monkeypatch, family):
    overrides = RESUME_FAMILIES[family]
    full = trainer.train(compose_cfg(overrides), tmp_path / "full")
    w_full = load_checkpoint(tmp_path / "full" / "checkpoints" / "last.pt")["algo"]["w"]

    calls = {"n": 0}
    step = MEMRL.step

    def interrupted_step(self, sampler):
        calls["n"] += 1
        if calls["n"] == 4:                        # Ctrl-C in the middle of iteration 4
            raise KeyboardInterrupt
        return step(self, sampler)

    monkeypatch.setattr(MEMRL, "step", interrupted_step)
    with pytest.raises(KeyboardInterrupt):
        trainer.train(compose_cfg(overrides), tmp_path / "resumed")
    assert load_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")["iteration"] == 3
    monkeypatch.setattr(MEMRL, "step", step)
    resumed = trainer.train(compose_cfg(overrides), tmp_path / "resumed")
    w_resumed = load_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")["algo"]["w"]
    assert (w_full == w_resumed).all()
    assert _summary_without_time(full) == _summary_without_time(resumed)
    rows = (tmp_path / "resumed" / "metrics" / "scalars" / "train" / "adapted_return.csv").read_text().splitlines()
    every = compose_cfg(overrides).adapted_return_interval            # point_nav's preset: every 10th and at T
    assert [int(r.split(",")[0]) for r in rows] == [t for t in range(1, 6) if t % every == 0 or t == 5]
    rows = (tmp_path / "resumed" / "metrics" / "scalars" / "time" / "iter_ms.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in rows] == [1, 2, 3, 4, 5]     # nothing logged twice
    if family == "grid_alpha_schedule":        # α_t = 0.1 up to t/T = 0.2, then linear to 0.02 at T = 5
        rows = (tmp_path / "resumed" / "metrics" / "scalars" / "train" / "alpha.csv").read_text().splitlines()
        alphas = [float(r.split(",")[1]) for r in rows]
        assert alphas == pytest.approx([0.1, 0.08, 0.06, 0.04, 0.02])


@pytest.mark.parametrize("override, match", [
    ("algo.lam=0", r"lam must be > 0"),
    ("algo.alpha=0.9", r"algo\.alpha \* algo\.lam must be <= 1"),
    ("inner.beta=-0.1", r"inner\.beta"),
    ("inner.steps=0", r"inner\.steps \(K\)"),
    ("env.num_trajectories=0", r"env\.num_trajectories must be an integer >= 1"),
    ("env.horizon=0", r"env\.horizon must be an integer >= 1"),
    ("tasks.goal=[[0,0],[9,9]]", r"tasks\.goal \[\[9\.0, 9\.0\]\] lie outside the grid"),
])
def test_bad_input_fails_before_anything_runs(tmp_path, override, match):
    with pytest.raises(ValueError, match=match):
        trainer.train(compose_cfg([*TINY, override]), tmp_path)
    assert not (tmp_path / "summary.json").exists() and not (tmp_path / "checkpoints").exists()


@pytest.mark.slow
def test_memrl_learns_a_single_task(tmp_path):
    """Learning sanity: on one goal, MEMRL's adapted policy climbs from ~2% of J* to about half of it or more (from the
    centre start, which this check was sized for; the paper's uniform start takes longer)."""
    cfg = compose_cfg(["tasks.goal=[[3,3]]", "env.start=[0,0]", "algo.meta_batch_size=1", "iterations=60",
                       "eval_interval=20",
                       "progress=false", "inner=adam", "inner.beta=0.05", "estimator.baseline=leave_one_out"])
    summary = trainer.train(cfg, tmp_path)
    assert summary["initial"]["normalized_meta_return_mean"] < 0.1
    # mean over the evaluator's 3 adaptation draws (0.63, 0.23 and 0.82 here: one draw alone misleads)
    assert summary["normalized_adapted_return_mean"] > 0.45, summary
    torch.testing.assert_close(torch.tensor(summary["tasks"][0]["goal"]), torch.tensor([3, 3]))


def test_build_returns_the_runs_components_and_close_closes_both_samplers():
    import dataclasses

    parts = trainer.build(compose_cfg([*TINY, "logger=none"]))
    try:
        assert [f.name for f in dataclasses.fields(parts)] == [
            "tasks", "eval_tasks", "train_env", "eval_env", "policy", "algo", "evaluator", "train_sampler",
            "eval_sampler", "task_rng", "shard", "train_streams", "train_trajectories", "hints"]
        assert parts.algo.shard is parts.shard           # the algorithm is built with the shard, not given it later
        assert parts.algo.policy is parts.policy and parts.eval_env.batch_size[0] == len(parts.eval_tasks) == 3
        with pytest.raises(dataclasses.FrozenInstanceError):
            parts.algo = None
    finally:
        parts.close()
    closed = []

    class Closing:
        def __init__(self, name):
            self.name = name

        def close(self):
            closed.append(self.name)

    dataclasses.replace(parts, train_sampler=Closing("train"), eval_sampler=Closing("eval")).close()
    assert closed == ["train", "eval"]
