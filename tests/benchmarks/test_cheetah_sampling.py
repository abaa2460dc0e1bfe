"""The HalfCheetah-Vel sampling benchmark compares like with like and writes its report (no wall times asserted)."""

import math

import pytest
import torch

from benchmarks.cheetah_sampling import ACT, OBS, Raw, _policy
from tests.helpers import run_quick_benchmark

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow


def test_raw_loop_drives_the_simulator_with_the_pipeline_policys_actions():
    """The raw MLP is the pipeline policy's mean network (same weights, σ = 1), and one batch is N·H steps."""
    torch.manual_seed(0)
    policy = _policy()
    raw = Raw(1, 2, 3, policy)
    try:
        obs = torch.randn(5, OBS)
        loc, scale = policy.module[0].module(obs)
        torch.testing.assert_close(raw.net(obs), loc, rtol=0, atol=1e-6)
        assert raw.std == 1.0 and torch.equal(scale, torch.ones(5, ACT))
        assert raw.run() == 2 * 3
        assert raw.timer.seconds > 0          # the simulator's step and reset are timed
    finally:
        raw.close()


def test_quick_cheetah_sampling_benchmark_writes_json_and_markdown(tmp_path):
    stdout, report = run_quick_benchmark("cheetah_sampling", tmp_path)
    assert "| size B×D×H | implementation |" in stdout and "MEMRL meta-iteration" in stdout
    assert {"command", "commit", "machine", "setting", "sizes", "meta_iteration", "targets", "quick"} <= set(report)
    assert report["quick"] and report["threads"] == 1
    assert list(report["sizes"]) == ["2x2x10"]
    s = report["sizes"]["2x2x10"]
    assert s["transitions_per_batch"] == 2 * 2 * 10 and s["envs"] == 4
    for impl in ("raw", "pipeline"):
        r = s[impl]
        assert r["repeats"] == 3 and len(r["ms_all"]) == 3
        assert 0 < r["sim_ms"] <= r["ms"]
        assert math.isclose(r["transitions_per_s"], 40 / (r["ms"] / 1e3), rel_tol=1e-9)
    assert math.isclose(s["ratio"], s["pipeline"]["transitions_per_s"] / s["raw"]["transitions_per_s"])
    batch = s["batch"]
    assert batch["batch_size"] == [2, 2, 10] and batch["reward_shape"] == [2, 2, 10, 1]
    assert batch["observation_shape"] == [2, 2, 10, 17] and batch["action_shape"] == [2, 2, 10, 6]
    assert batch["reward_finite"] and math.isfinite(batch["reward_mean"]) and batch["truncated_at_last_step"]
    assert {"observation", "action", "next/reward", "next/done", "task/velocity"} <= set(batch["keys"])
    m = report["meta_iteration"]
    assert m["algo"] == "MEMRL" and "experiment=cheetah_vel" in m["overrides"]
    # MEMRL's inner loop draws one fresh batch per inner step
    assert m["batches"] == m["K"] == 3 and m["transitions"] == 3 * 2 * 2 * 10
    assert m["finite"] and 0 < m["sim_share"] < 1 and m["repeats"] == 3
    assert [t["size"] for t in report["targets"]] == ["2x2x10"] and isinstance(report["targets"][0]["met"], bool)
    md = (tmp_path / "cheetah_sampling.md").read_text()
    assert "python benchmarks/cheetah_sampling.py --quick" in md and "pipeline ≥ 0.8×" in md and "shared" in md
