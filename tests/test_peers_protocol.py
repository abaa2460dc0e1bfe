"""The pieces of the peers' protocol (experiment=point_nav): equal sampled transitions for every algorithm, the
one-step headline whatever the algorithm's K, and pytorch-maml-rl's initialisation."""

import math

import pytest
import torch

from memrl_trl import trainer
from memrl_trl.build import apply_transition_budget
from memrl_trl.modules.gaussian import GaussianPolicyNetwork
from memrl_trl.validation import ConfigError
from tests.helpers import compose_cfg

SMALL = ["experiment=point_nav", "algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=10",
         "tasks.num_eval_tasks=2", "evaluator.episodes=2", "eval_interval=100", "progress=false", "logger=none",
         "policy.hidden=8"]


@pytest.mark.parametrize("algo, K, batches", [
    ("memrl", 2, 2), ("maml_trpo", 1, 2), ("fomaml", 1, 2), ("maml", 1, 2), ("reptile", 3, 3), ("multitask", 1, 1),
])
def test_every_algorithm_samples_the_transition_budget(tmp_path, algo, K, batches):
    """The iterations come from the budget and the batches one meta-iteration draws; the sampler's own count of
    the transitions the algorithm's steps drew (not the evaluations or the diagnostic batch) is that budget."""
    per_iteration = batches * 2 * 2 * 10
    cfg = compose_cfg([*SMALL, f"algo={algo}", f"inner.steps={K}", f"transitions={3 * per_iteration + 5}"])
    applied = apply_transition_budget(cfg)
    assert (applied.iterations, applied.transitions, cfg.iterations) == (3, None, None)
    summary = trainer.train(cfg, tmp_path)
    assert summary["iterations"] == 3
    assert summary["train_transitions"] == 3 * per_iteration


def test_a_budget_below_one_iteration_is_refused_with_the_fix():
    with pytest.raises(ConfigError, match="less than one meta-iteration"):
        apply_transition_budget(compose_cfg([*SMALL, "transitions=10"]))
    with pytest.raises(ConfigError, match="transitions"):
        trainer.train(compose_cfg([*SMALL, "transitions=-3"]))
    with pytest.raises(ConfigError, match="add transitions=null"):        # iterations=N on a preset with a budget
        trainer.train(compose_cfg([*SMALL, "iterations=3"]))


def test_the_adapted_score_is_the_curve_at_adapted_step(tmp_path):
    """MEMRL with K = 2 and evaluator.adapted_step=1: "adapted" is θ¹, the curve still has θ² (and the summary's
    adapted mean is the curve's k = 1 mean)."""
    import json

    trainer.train(compose_cfg([*SMALL, "algo=memrl", "inner.steps=2", "iterations=1", "transitions=null"]), tmp_path)
    last = json.loads((tmp_path / "eval_history.json").read_text())[-1]
    assert last["curve"]["k"] == [0, 1, 2]
    for name in ("sampled_adapted_return", "sampled_undiscounted_adapted_return"):
        curve = last["curve"][name.replace("_adapted", "")]
        torch.testing.assert_close(torch.tensor(last[name]), torch.tensor(curve[1]))
        assert last[name] != curve[2]
    with pytest.raises(ValueError, match="adapted_step"):
        trainer.build(compose_cfg([*SMALL, "evaluator.adapted_step=0"]))


def test_xavier_init_is_pytorch_maml_rls():
    net = GaussianPolicyNetwork(obs_dim=2, action_dim=2, hidden=64, init="xavier")
    for linear in net.mean._linears:
        fan_out, fan_in = linear.weight.shape
        bound = math.sqrt(6.0 / (fan_in + fan_out))
        largest = float(linear.weight.detach().abs().max())
        assert 0.8 * bound < largest <= bound
        assert torch.count_nonzero(linear.bias) == 0
    assert torch.count_nonzero(net.log_std) == 0                       # σ = 1
    with pytest.raises(ValueError, match="policy.init"):
        GaussianPolicyNetwork(obs_dim=2, action_dim=2, init="orthogonal")


def test_the_exact_evaluator_scores_the_iterate_at_adapted_step(tmp_path):
    """On the grid (exact J) with K = 3 and evaluator.adapted_step=2, the adapted return is the curve's k = 2."""
    import json

    from tests.helpers import TINY

    trainer.train(compose_cfg([*TINY, "inner.steps=3", "iterations=1", "evaluator.adapted_step=2"]), tmp_path)
    last = json.loads((tmp_path / "eval_history.json").read_text())[-1]
    curve = last["curve"]["normalized_return"]
    torch.testing.assert_close(torch.tensor(last["normalized_adapted_return"]), torch.tensor(curve[2]))
    assert last["inner_steps"] == [2.0, 2.0, 2.0]
