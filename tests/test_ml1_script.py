"""experiments/ml1.py's table: the first and last evaluations of each seed, with CIs over seeds."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import ml1  # noqa: E402
from _common import ci95  # noqa: E402


def _history(first: dict, last: dict, T: int = 60) -> list[dict]:
    keys = [k for _, k, _ in ml1.SCORES]
    return [{"iteration": 0, "mean": dict(zip(keys, first))}, {"iteration": 20, "mean": {}},
            {"iteration": T, "mean": dict(zip(keys, last))}]


def test_the_table_reads_the_first_and_last_evaluation_of_every_seed():
    histories = {"memrl_seed_0": _history((0.0, 0.1, 120.0, 160.0), (0.4, 0.6, 540.0, 650.0)),
                 "memrl_seed_1": _history((0.0, 0.0, 110.0, 150.0), (0.5, 0.7, 560.0, 640.0)),
                 "memrl_seed_2": _history((0.1, 0.0, 100.0, 170.0), (0.2, 0.5, 500.0, 600.0))}
    t = ml1.table(histories)
    assert t["t"] == [0, 60]
    success = t["success rate, θ̃"]
    assert success["per_seed"] == [[0.1, 0.6], [0.0, 0.7], [0.0, 0.5]]
    assert success["mean"] == pytest.approx([0.1 / 3, 0.6])
    assert success["ci95"][1] == pytest.approx(list(ci95([0.6, 0.7, 0.5])))
    assert success["ci95"][0][0] == 0.0                       # a share is clipped to [0, 1]
    ret = t["undiscounted return, w"]
    assert ret["ci95"][1] == pytest.approx(list(ci95([540.0, 560.0, 500.0], -1e9, 1e9)))


def test_runs_evaluated_at_other_iterations_or_without_success_are_refused():
    good = _history((0.0, 0.0, 1.0, 1.0), (0.0, 0.0, 1.0, 1.0))
    with pytest.raises(SystemExit, match="different iterations"):
        ml1.table({"a": good, "b": _history((0.0,) * 4, (0.0,) * 4, T=40)})
    no_success = [{"iteration": 0, "mean": {"sampled_meta_return": 1.0}}]
    with pytest.raises(SystemExit, match="no 'sampled_meta_success'"):
        ml1.table({"a": no_success})
