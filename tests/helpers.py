"""Shared helpers for tests that compose the project's Hydra config."""

import math
from pathlib import Path

from memrl_trl.adaptation.source import SampledSource
from memrl_trl.cli import compose_config

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

#: the paper's grid: the setting most tests shrink (the default run is experiment=tuned); a later experiment=...
#: in the same override list wins, as on Hydra's command line
PAPER = "experiment=paper"

#: overrides that make a run take about a second
TINY = [
    PAPER, "iterations=3", "eval_interval=2", "checkpoint_interval=1", "progress=false",
    "env.num_trajectories=3", "env.horizon=6", "policy.hidden=8", "inner.steps=2",
]


def assert_same_run(a: Path, b: Path) -> None:
    """Two run dirs hold the same run: the same iteration, bit-identical w, the same evaluation history and every
    logged scalar but the wall times (e.g. one process against a torchrun job of the same config)."""
    import json

    import torch

    from memrl_trl.checkpoint import load_checkpoint

    def metrics(run: Path) -> dict:
        return {str(f.relative_to(run)): f.read_text() for f in sorted((run / "metrics").rglob("*.csv"))
                if "time" not in f.parts}

    sa, sb = (load_checkpoint(r / "checkpoints" / "last.pt") for r in (a, b))
    assert sa["iteration"] == sb["iteration"]
    for key, value in sa["algo"]["w"].items(True, True):
        assert torch.equal(value, sb["algo"]["w"][key]), key
    assert json.dumps(sa["history"]) == json.dumps(sb["history"])          # rank 0's evaluations
    assert metrics(a) == metrics(b)


def assert_close_run(a: Path, b: Path, rtol: float = 1e-5, atol: float = 1e-6) -> None:
    """Two run dirs hold the same run up to float rounding: the same iteration, w and evaluations within
    ``rtol``/``atol``. For a split whose tasks' blocks sit at other memory offsets than in one process: BLAS kernels
    may round differently on unaligned blocks (measured on an AMD EPYC: a [2, 2, 27] baddbmm gives task 1 one ulp
    apart from the same task alone), so bit-identity holds only where the blocks' alignment matches."""
    import json

    import torch

    from memrl_trl.checkpoint import load_checkpoint

    sa, sb = (load_checkpoint(r / "checkpoints" / "last.pt") for r in (a, b))
    assert sa["iteration"] == sb["iteration"]
    for key, value in sa["algo"]["w"].items(True, True):
        torch.testing.assert_close(value, sb["algo"]["w"][key], rtol=rtol, atol=atol, msg=str(key))
    ha, hb = (json.loads((r / "eval_history.json").read_text()) for r in (a, b))
    assert [h["iteration"] for h in ha] == [h["iteration"] for h in hb]
    for x, y in zip(ha, hb):
        for key, value in x["mean"].items():
            torch.testing.assert_close(torch.tensor(value), torch.tensor(y["mean"][key]), rtol=1e-4, atol=1e-4)


#: the summary's keys that measure wall time (they differ between two runs of the same config)
WALL_TIME_KEYS = ("wall_time_s", "train_transitions_per_s")


def replay_policy(actions):
    """A policy for ``env.rollout`` that plays ``actions`` in order, so that a bare and a wrapped env see the same."""
    steps = iter(actions)

    def policy(td):
        td["action"] = next(steps)
        return td

    return policy


def without_wall_times(summary: dict) -> dict:
    """A summary without the keys that measure wall time: what two runs of one config must share exactly."""
    return {k: v for k, v in summary.items() if k not in WALL_TIME_KEYS}


def compose_cfg(overrides=()):
    """The project's config for ``overrides`` on top of the paper's grid (unless they name another preset)."""
    return compose_config(PAPER, *overrides)


class RecordingSampler(SampledSource):
    """A sampler that keeps every batch it hands out and the parameters it drew it from, to replay them."""

    def __init__(self, sampler):
        self.sampler, self.batches, self.params = sampler, [], []

    @property
    def num_tasks(self):
        return self.sampler.num_tasks

    def set_tasks(self, goals):
        self.sampler.set_tasks(goals)

    def sample(self, params=None):
        batch = self.sampler.sample(params)
        self.batches.append(batch.clone())
        self.params.append(None if params is None else params.detach().clone())
        return batch


def run_quick_benchmark(name: str, out) -> tuple[str, dict]:
    """Run ``benchmarks/<name>.py --quick --out OUT``; return its stdout (the table) and its JSON report."""
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, f"benchmarks/{name}.py", "--quick", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout, json.loads((out / f"{name}.json").read_text())


def optimal_return_by_hand(goal, cfg):
    """J* of a grid goal, by hand: from a start L = ‖goal - start‖₁ moves away the best policy walks a shortest
    path, then pauses on the goal, so step h earns r = exp(-max(L - h - 1, 0)) and J* = Σ_{h<H} γ^h r_h
    (averaged over the cells when the start is uniform)."""
    size, horizon, gamma, start = cfg.env.size, cfg.env.horizon, cfg.gamma, cfg.env.start
    cells = [(x, y) for x in range(-size, size + 1) for y in range(-size, size + 1)]
    starts = cells if start == "uniform" else [tuple(start)]
    L = [abs(goal[0] - x) + abs(goal[1] - y) for x, y in starts]
    return sum(gamma**h * math.exp(-max(n - h - 1, 0)) for n in L for h in range(horizon)) / len(starts)
