"""``adapted_return_interval``: the trainer's batch at θ̃ behind train/adapted_return is sampled every N iterations
(and at T) only, and, drawing from streams of its own, changes no training batch: w ends the same for every N."""

import pytest

from memrl_trl import trainer
from memrl_trl.checkpoint import load_checkpoint
from tests.helpers import TINY, compose_cfg
from tests.test_trainer import POINT_TINY


def _csv_steps(path):
    """The steps a scalar was logged at (none: a task no meta-batch drew on those iterations has no file)."""
    return [int(row.split(",")[0]) for row in path.read_text().splitlines()] if path.exists() else []


def _steps(run, *metric):
    return _csv_steps(run.joinpath("metrics", "scalars", *metric[:-1], metric[-1] + ".csv"))


def _w(run):
    return load_checkpoint(run / "checkpoints" / "last.pt")["algo"]["w"]


@pytest.mark.parametrize("family, overrides", [
    ("grid", [*TINY, "iterations=5"]),
    ("point_nav", POINT_TINY),
], ids=["grid", "point_nav"])
def test_every_nth_iteration_samples_the_metric_batch_and_w_is_unchanged(tmp_path, family, overrides):
    every = trainer.train(compose_cfg([*overrides, "adapted_return_interval=1"]), tmp_path / "every")
    third = trainer.train(compose_cfg([*overrides, "adapted_return_interval=3"]), tmp_path / "third")
    assert (_w(tmp_path / "every") == _w(tmp_path / "third")).all()            # bit for bit
    assert every["tasks"] == third["tasks"]                                      # the same evaluations
    assert _steps(tmp_path / "every", "train", "adapted_return") == [1, 2, 3, 4, 5]
    assert _steps(tmp_path / "third", "train", "adapted_return") == [3, 5]      # every 3rd and the last
    assert _steps(tmp_path / "third", "train", "adapted_undiscounted_return") == [3, 5]
    assert _steps(tmp_path / "third", "time", "iter_ms") == [1, 2, 3, 4, 5]     # the other metrics every time
    assert _steps(tmp_path / "every", "train", "meta_grad_norm") == _steps(tmp_path / "third", "train",
                                                                           "meta_grad_norm")
    if family == "grid":                       # the paper's 3 goals, 2 per meta-batch: per-task logs as well
        for run, adapted in (("every", [1, 2, 3, 4, 5]), ("third", [3, 5])):
            tasks = sorted((tmp_path / run / "metrics" / "scalars" / "train").glob("task_*"))
            assert len(tasks) == 3
            pre = [t for task in tasks for t in _csv_steps(task / "pre_adaptation_return.csv")]
            post = [t for task in tasks for t in _csv_steps(task / "adapted_return.csv")]
            assert sorted(pre) == sorted(2 * [1, 2, 3, 4, 5])           # B = 2 tasks an iteration
            assert sorted(post) == sorted(2 * adapted)


def test_an_algorithm_with_its_own_batch_at_theta_logs_it_every_iteration(tmp_path):
    """MAML-TRPO samples its post-adaptation episodes for its meta-step: the metric reuses them at no cost."""
    trainer.train(compose_cfg([*POINT_TINY, "algo=maml_trpo", "adapted_return_interval=4"]), tmp_path)
    assert _steps(tmp_path, "train", "adapted_return") == [1, 2, 3, 4, 5]


@pytest.mark.parametrize("value", ["0", "null", "2.5"])
def test_the_interval_must_be_a_positive_integer(tmp_path, value):
    with pytest.raises(ValueError, match="adapted_return_interval must be an integer >= 1"):
        trainer.train(compose_cfg([*TINY, f"adapted_return_interval={value}"]), tmp_path)
    assert not (tmp_path / "checkpoints").exists()
