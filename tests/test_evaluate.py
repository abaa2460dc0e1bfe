"""`python -m memrl_trl.evaluate RUN_DIR [overrides]` on tiny runs: the curve's points are the exact returns
of the algorithm's own adaptation, k = 0 is w itself, and overrides select goals, starting points and solvers."""

import json
import subprocess
import sys

import pytest
import torch

from memrl_trl import trainer
from memrl_trl.checkpoint import load_checkpoint
from memrl_trl.evaluate import adaptation_curve, evaluate_run, parse_overrides
from memrl_trl.exact import ExactOracle, TabularGrid
from tests.helpers import ROOT, TINY, compose_cfg


@pytest.fixture(scope="module")
def exact_run(tmp_path_factory):
    """A tiny run with exact gradients: its adaptation is deterministic, so curves compare exactly."""
    out = tmp_path_factory.mktemp("exact_run")
    summary = trainer.train(compose_cfg([*TINY, "exact=true", "logger=none"]), out)
    return out, summary


def test_curve_starts_at_w_and_reaches_the_trainers_adapted_return_at_K(exact_run, tmp_path):
    run, summary = exact_run
    res = evaluate_run(run, ["eval.max_steps=4", "eval.repeats=2", f"eval.out={tmp_path}"])
    assert res["steps"] == [0, 1, 2, 3, 4] and res["K"] == 2
    per_goal = torch.tensor(res["normalized_return_per_goal"])                       # [N, k]
    meta = torch.tensor([t["normalized_meta_return"] for t in summary["tasks"]])
    adapted = torch.tensor([t["normalized_adapted_return"] for t in summary["tasks"]])
    torch.testing.assert_close(per_goal[:, 0], meta)          # k = 0: the meta-policy w
    torch.testing.assert_close(per_goal[:, 2], adapted)       # k = K: what the trainer's evaluation measured
    assert res["normalized_return_std_over_repeats"] == pytest.approx([0.0] * 5, abs=1e-6)   # exact: no noise
    assert json.loads((tmp_path / "adaptation_curve.json").read_text())["steps"] == res["steps"]
    assert (tmp_path / "adaptation_curve.png").read_bytes()[:4] == b"\x89PNG"


def test_every_point_is_the_exact_return_after_k_steps_of_adapt(exact_run):
    """Recording the iterates of one long adaptation == adapting k steps from scratch, for every k."""
    run, _ = exact_run
    cfg = compose_cfg([*TINY, "exact=true", "logger=none"])
    parts = trainer.build(cfg)
    algo, goals = parts.algo, parts.eval_tasks["goal"]
    tab = parts.eval_env.exact_model(cfg.gamma)
    algo.load_state_dict(load_checkpoint(run / "checkpoints" / "last.pt")["algo"])
    oracle = ExactOracle(TabularGrid.from_env(parts.eval_env, cfg.gamma), algo.policy, num_tasks=len(goals))
    curve = adaptation_curve(algo, oracle, tab, goals, max_steps=3)
    j_star = tab.optimal_return(goals)
    for k in range(4):
        if k == 0:
            theta = algo.w.data.expand(len(goals))
        else:
            theta = algo.adapt(oracle, steps=k).theta
        want = tab.expected_return(tab.policy_probs(algo.policy, theta), goals) / j_star
        torch.testing.assert_close(curve[k], want.detach())


def test_held_out_goals_random_init_and_solver_overrides(exact_run, tmp_path):
    run, _ = exact_run
    res = evaluate_run(run, ["tasks=uniform", "tasks.num_eval_tasks=4", "inner.beta=0.05", "eval.init=random",
                             "eval.max_steps=2", "eval.repeats=2", f"eval.out={tmp_path}", "eval.name=ho"])
    assert res["init"] == "random"
    # the goals are the uniform sampler's first 4 held-out cells, less those the run trained on (the paper's goals)
    from memrl_trl.envs import UniformTaskSampler
    sampler = UniformTaskSampler(size=5, held_out_fraction=0.2, split_seed=0, num_eval_tasks=4)
    first = [tuple(g) for g in sampler.eval_tasks()["goal"].int().tolist()]
    trained = {tuple(g) for g in compose_cfg(TINY).tasks.goal}
    assert trained & set(first), "the check needs a held-out cell that is also a paper goal"
    assert [tuple(g) for g in res["goals"]] == [g for g in first if g not in trained]
    assert res["dropped_training_tasks"] == len(trained & set(first))
    # two random initialisations differ, so the repeats disagree at k = 0
    assert res["normalized_return_std_over_repeats"][0] > 0
    assert (tmp_path / "ho.json").exists()


def test_evaluating_on_the_training_tasks_drops_none_and_an_all_trained_held_out_set_is_refused(exact_run, tmp_path,
                                                                                                 caplog):
    run, _ = exact_run
    res = evaluate_run(run, ["eval.max_steps=1", "eval.repeats=1", f"eval.out={tmp_path}"])
    assert res["dropped_training_tasks"] == 0 and len(res["goals"]) == 3      # the paper's goals, its own pool
    with caplog.at_level("INFO", logger="memrl_trl.evaluate"):
        res = evaluate_run(run, ["tasks=uniform", "tasks.num_eval_tasks=4", "eval.max_steps=1", "eval.repeats=1",
                                 f"eval.out={tmp_path}"])
    assert res["dropped_training_tasks"] >= 1
    assert any("dropped 1 of the 4 evaluation tasks that this run trained on" in r.getMessage()
               for r in caplog.records)
    # a held-out list made only of the run's training goals leaves nothing to evaluate
    from omegaconf import OmegaConf

    from memrl_trl.envs import FixedTaskSampler
    from memrl_trl.evaluate import _exclude_run_training_tasks
    only_trained = FixedTaskSampler(goal=[[0, 0]], held_out={"goal": [[-4, 3]]})
    run_config = OmegaConf.to_container(compose_cfg(TINY))
    with pytest.raises(ValueError, match="every one of the 1 held-out evaluation tasks is a task this run trained"):
        _exclude_run_training_tasks(only_trained, run_config)


@pytest.mark.slow
def test_init_from_another_run_and_the_cli(exact_run, tmp_path):
    run, _ = exact_run
    a = evaluate_run(run, ["eval.max_steps=1", "eval.repeats=1", f"eval.out={tmp_path / 'a'}", f"eval.init={run}"])
    b = evaluate_run(run, ["eval.max_steps=1", "eval.repeats=1", f"eval.out={tmp_path / 'b'}"])
    assert a["normalized_return_mean"] == pytest.approx(b["normalized_return_mean"])
    out = tmp_path / "cli"
    subprocess.run([sys.executable, "-m", "memrl_trl.evaluate", str(run), "eval.max_steps=1", "eval.repeats=1",
                    f"eval.out={out}"], cwd=ROOT, check=True, capture_output=True, timeout=300)
    assert json.loads((out / "adaptation_curve.json").read_text())["normalized_return_mean"] == \
        pytest.approx(b["normalized_return_mean"])


def test_the_cli_refuses_bad_input_with_one_line_and_exit_2(exact_run, tmp_path):
    run, _ = exact_run
    for args in ([str(tmp_path / "no_run")], [str(run), "eval.goals=neither"]):
        done = subprocess.run([sys.executable, "-m", "memrl_trl.evaluate", *args], cwd=ROOT, capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 2, done.stderr
        assert "Traceback" not in done.stderr and done.stderr.strip().splitlines()[-1].startswith("error: ")


def test_bad_inputs_say_how_to_fix_them(exact_run, tmp_path):
    run, _ = exact_run
    with pytest.raises(FileNotFoundError, match="checkpoints/last.pt"):
        evaluate_run(tmp_path, [])
    with pytest.raises(ValueError, match="unknown evaluation option 'eval.step'"):
        parse_overrides(["eval.step=3"])
    with pytest.raises(ValueError, match="not key=value"):
        parse_overrides(["tasks"])
    with pytest.raises(ValueError, match=r"no conf/tasks/nope\.yaml; options: .*paper, point_navigation, uniform"):
        evaluate_run(run, ["tasks=nope"])
    with pytest.raises(ValueError, match="do not fit this run's policy"):
        evaluate_run(run, ["policy.hidden=5", "eval.max_steps=1", "eval.repeats=1", f"eval.out={tmp_path}"])


@pytest.mark.parametrize("option", ["inner/peers", "inner/tuned", "algo/memrl_tuned", "algo/memrl_plain_step",
                                    "policy/mlp_wide"])
def test_a_group_override_comes_with_its_options_own_defaults(option):
    """``inner=tuned`` (``defaults: [adam]``) is Hydra's composition of that option, ``_target_`` included: the node
    train.py would run with it (experiment=none: the option alone, with no preset's values on top)."""
    from hydra.utils import get_class, get_method
    from omegaconf import OmegaConf

    from memrl_trl.cli import compose_config
    from memrl_trl.run_overrides import apply_overrides

    group, name = option.split("/")
    run_cfg = compose_cfg(TINY)
    cfg = apply_overrides(run_cfg, [f"{group}={name}"])
    node = cfg[group]
    assert "_target_" in node, OmegaConf.to_yaml(node)
    (get_method if group == "policy" else get_class)(node._target_)           # it names something importable
    want = compose_config(f"{group}={name}", "experiment=none")[group]
    assert OmegaConf.to_container(node) == OmegaConf.to_container(want)
    # a value override after the swap still applies to the swapped-in node
    key = {"inner": "steps", "algo": "meta_batch_size", "policy": "hidden"}[group]
    assert apply_overrides(cfg, [f"{group}.{key}=3"])[group][key] == 3


def test_a_group_option_that_sets_global_keys_is_refused():
    from memrl_trl.run_overrides import apply_overrides

    with pytest.raises(ValueError, match="regime=peers: conf/regime/peers.yaml sets keys across the whole config"):
        apply_overrides(compose_cfg(TINY), ["regime=peers"])
