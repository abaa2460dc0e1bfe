"""The scaling benchmark runs one and two processes, and one process with two threads, of the same training and
writes its report (no wall times asserted)."""

import pytest

from tests.helpers import run_quick_benchmark

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow


def test_quick_scaling_benchmark_writes_json_and_markdown(tmp_path):
    stdout, report = run_quick_benchmark("scaling", tmp_path)
    assert "| setting | processes × threads | median iteration (ms) |" in stdout
    assert "| grid | 1 × 2 |" in stdout
    assert {"command", "commit", "machine", "torch", "quick", "settings", "allreduce_ms"} <= set(report)
    row = report["settings"]["grid"]
    assert set(row["processes"]) == {"1", "2"}
    for p in (*row["processes"].values(), row["two_threads"]):
        assert [len(run) for run in p["iteration_ms"]] == [row["iterations"]] == [4] and p["median_iteration_ms"] > 0
        assert p["same_transitions"] and p["transitions_per_s"] > 0
    assert row["same_w"] is True                      # 2 processes ended with 1 process's w
    assert isinstance(row["same_w_two_threads"], bool)  # reported, not required (see the script)
    threads = row["processes"]["1"]["median_iteration_ms"] / row["two_threads"]["median_iteration_ms"]
    assert abs(row["speedup_two_threads"] - threads) < 0.01
    ratio = row["processes"]["1"]["median_iteration_ms"] / row["processes"]["2"]["median_iteration_ms"]
    assert abs(row["speedup"] - ratio) < 0.01          # the ratio of the (rounded) medians
    assert row["allreduce_bytes_per_iteration"] == 8 * row["theta_numel"] > 0
    assert {"1", str(2**20), str(row["theta_numel"])} <= set(report["allreduce_ms"])
    assert (tmp_path / "scaling.md").read_text().startswith("# Task-parallel scaling")
