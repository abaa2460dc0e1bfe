"""The grid keeps its numbers: tiny runs of every algorithm give the values recorded in ``tests/data/grid_golden.json``.

The file holds, for tiny runs of every algorithm (and the direct backend, the exact oracle, the tuned preset, the
leave-one-out baseline), the per-task summary, the evaluation history and the final w, with one evaluation draw
(``evaluator.repeats=1``); with more draws the training (w) is unchanged and draw 0 is the same draw. The values
were first recorded before the trainer became family-agnostic and were reproduced bit for bit until the per-task
random streams (``memrl_trl/streams.py``) changed every training trajectory; ``tests/data/regenerate_grid_golden.py``
recorded them again then, and rewrites them whenever a change is meant to change them.
"""

import json
from pathlib import Path

import pytest
import torch

from memrl_trl import trainer
from memrl_trl.checkpoint import load_checkpoint
from tests.helpers import compose_cfg

GOLDEN = json.loads((Path(__file__).parent / "data" / "grid_golden.json").read_text())


def _flat_w(run_dir: Path) -> list[float]:
    w = load_checkpoint(run_dir / "checkpoints" / "last.pt")["algo"]["w"]
    return torch.cat([v.reshape(-1) for _, v in sorted(w.items(True, True), key=lambda kv: str(kv[0]))]).tolist()


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_grid_numbers_are_unchanged(tmp_path, case):
    gold = GOLDEN[case]
    summary = trainer.train(compose_cfg([*gold["overrides"], "evaluator.repeats=1"]), tmp_path)
    assert _flat_w(tmp_path) == gold["w"]
    for mine, theirs in zip(summary["tasks"], gold["summary_tasks"], strict=True):
        assert {k: mine[k] for k in theirs} == theirs
    history = json.loads((tmp_path / "eval_history.json").read_text())
    for mine, theirs in zip(history, gold["history"], strict=True):
        assert {k: mine[k] for k in theirs} == theirs


@pytest.mark.slow
def test_more_evaluation_draws_leave_training_and_draw_zero_unchanged(tmp_path):
    gold = GOLDEN["memrl"]
    summary = trainer.train(compose_cfg([*gold["overrides"], "evaluator.repeats=3"]), tmp_path)
    assert _flat_w(tmp_path) == gold["w"]
    history = json.loads((tmp_path / "eval_history.json").read_text())
    for mine, theirs in zip(history, gold["history"], strict=True):
        normalized = torch.tensor(theirs["adapted_return"]) / torch.tensor(theirs["optimal_return"])   # float32
        assert mine["draws"]["normalized_adapted_return"][0] == normalized.tolist()
        assert mine["draws"]["sampled_adapted_return"][0] == theirs["sampled_adapted_return"]
        assert mine["repeats"] == 3 and mine["meta_return"] == theirs["meta_return"]
    # the reported value is the mean over the 3 draws, which differ from one another
    draws = history[-1]["draws"]["normalized_adapted_return"]
    assert len({tuple(d) for d in draws}) == 3
    means = [sum(d[i] for d in draws) / 3 for i in range(len(draws[0]))]
    torch.testing.assert_close(torch.tensor(summary["tasks"][0]["normalized_adapted_return"]),
                               torch.tensor(means[0]), rtol=1e-12, atol=0)
