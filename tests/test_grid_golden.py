"""The grid keeps its numbers: tiny runs of every algorithm give the values recorded in ``tests/data/grid_golden.json``.

The file holds, for tiny runs of every algorithm (and the direct backend, the exact oracle, the tuned preset, the
leave-one-out baseline), the per-task summary, the evaluation history and the final w, with one evaluation draw
(``evaluator.repeats=1``); with more draws the training (w) is unchanged and draw 0 is the same draw. The values
were first recorded before the trainer became family-agnostic and were reproduced bit for bit until the per-task
random streams (``memrl_trl/streams.py``) changed every training trajectory; ``tests/data/regenerate_grid_golden.py``
recorded them again then, and rewrites them whenever a change is meant to change them.

The values are compared with a tolerance, not bit for bit: they were recorded on one CPU, and another CPU or BLAS
path (AVX2 against AVX-512, another summation order in a matmul) rounds float32 differently, by an ulp (~6e-8
relative) per operation. A tiny run's few iterations carry such a difference into w and the returns without
growing it much: one ulp was what an AMD EPYC gave against the Intel Xeon that recorded an earlier version. RTOL =
1e-5 (about 80 float32 ulps) covers that with room, and is still far below any change a code edit makes to these
numbers (a changed estimator, step or stream moves them in the second or third digit). Bit-identity is a property
within one machine, tested where it holds: resume, 1 against N processes, direct against collector. The last test
reruns this file with torch's non-vectorised kernels (``ATEN_CPU_CAPABILITY=default``), another summation order as
another CPU would have: compared bit for bit, 10 of its 11 cases failed there (measured on an AMD EPYC).
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from memrl_trl import trainer
from memrl_trl.checkpoint import load_checkpoint
from tests.helpers import compose_cfg

GOLDEN = json.loads((Path(__file__).parent / "data" / "grid_golden.json").read_text())


#: the tolerance of every recorded float (module docstring): relative, with an absolute floor for values near 0
RTOL, ATOL = 1e-5, 1e-6


def _assert_close(mine, theirs, where: str = "") -> None:
    """``mine`` matches the recorded ``theirs``: floats within RTOL/ATOL, everything else (ints, strings, keys,
    lengths) exactly."""
    if isinstance(theirs, dict):
        assert isinstance(mine, dict) and theirs.keys() <= mine.keys(), f"{where}: keys {sorted(theirs)}"
        for k, v in theirs.items():
            _assert_close(mine[k], v, f"{where}.{k}")
    elif isinstance(theirs, list):
        assert isinstance(mine, list) and len(mine) == len(theirs), f"{where}: length {len(theirs)}"
        for i, (m, t) in enumerate(zip(mine, theirs)):
            _assert_close(m, t, f"{where}[{i}]")
    elif isinstance(theirs, float) and not isinstance(mine, bool) and isinstance(mine, (int, float)):
        assert math.isclose(mine, theirs, rel_tol=RTOL, abs_tol=ATOL), f"{where}: {mine!r} against {theirs!r}"
    else:
        assert mine == theirs, f"{where}: {mine!r} against {theirs!r}"


def _flat_w(run_dir: Path) -> list[float]:
    w = load_checkpoint(run_dir / "checkpoints" / "last.pt")["algo"]["w"]
    return torch.cat([v.reshape(-1) for _, v in sorted(w.items(True, True), key=lambda kv: str(kv[0]))]).tolist()


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(GOLDEN))
def test_grid_numbers_are_unchanged(tmp_path, case):
    gold = GOLDEN[case]
    summary = trainer.train(compose_cfg([*gold["overrides"], "evaluator.repeats=1"]), tmp_path)
    _assert_close(_flat_w(tmp_path), gold["w"], "w")
    _assert_close(summary["tasks"], gold["summary_tasks"], "summary.tasks")
    _assert_close(json.loads((tmp_path / "eval_history.json").read_text()), gold["history"], "eval_history")


@pytest.mark.slow
def test_more_evaluation_draws_leave_training_and_draw_zero_unchanged(tmp_path):
    gold = GOLDEN["memrl"]
    summary = trainer.train(compose_cfg([*gold["overrides"], "evaluator.repeats=3"]), tmp_path)
    _assert_close(_flat_w(tmp_path), gold["w"], "w")
    history = json.loads((tmp_path / "eval_history.json").read_text())
    for mine, theirs in zip(history, gold["history"], strict=True):
        normalized = torch.tensor(theirs["adapted_return"]) / torch.tensor(theirs["optimal_return"])   # float32
        _assert_close(mine["draws"]["normalized_adapted_return"][0], normalized.tolist(), "draw 0")
        _assert_close(mine["draws"]["sampled_adapted_return"][0], theirs["sampled_adapted_return"], "draw 0")
        assert mine["repeats"] == 3
        _assert_close(mine["meta_return"], theirs["meta_return"], "meta_return")
    # the reported value is the mean over the 3 draws, which differ from one another
    draws = history[-1]["draws"]["normalized_adapted_return"]
    assert len({tuple(d) for d in draws}) == 3
    means = [sum(d[i] for d in draws) / 3 for i in range(len(draws[0]))]
    # the evaluator averages in float32, in the SIMD order of the CPU's kernels: equal up to a float32 ulp or two
    torch.testing.assert_close(torch.tensor(summary["tasks"][0]["normalized_adapted_return"]),
                               torch.tensor(means[0]), rtol=1e-6, atol=0)


def test_the_tolerance_takes_an_ulp_and_refuses_a_change():
    recorded = -0.18047258257865906                 # w[53] recorded on one CPU; the next value is another CPU's
    _assert_close({"w": [-0.18047259747982025]}, {"w": [recorded]})
    with pytest.raises(AssertionError, match=r"w\[0\]"):
        _assert_close({"w": [recorded * (1 + 1e-4)]}, {"w": [recorded]})
    with pytest.raises(AssertionError, match="iteration"):
        _assert_close({"iteration": 3}, {"iteration": 4})
    with pytest.raises(AssertionError, match="length"):
        _assert_close([0.1, 0.2], [0.1])


@pytest.mark.slow
def test_the_recorded_numbers_hold_on_another_kernel_path():
    env = {**os.environ, "ATEN_CPU_CAPABILITY": "default"}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k",
                           "not another_kernel_path"], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
