"""The before/after benchmark trains the same setting with an older commit's code and this checkout's, and
writes its report (no wall times asserted)."""

import json
import subprocess
import sys

import pytest

from tests.helpers import ROOT

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow


def _run(*args):
    return subprocess.run([sys.executable, "benchmarks/before_after.py", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_quick_before_after_of_the_same_commit_keeps_w_and_cleans_up(tmp_path):
    worktrees = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
    proc = _run("--quick", "--before", "HEAD", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| setting | side | commit |" in proc.stdout
    report = json.loads((tmp_path / "before_after.json").read_text())
    row = report["settings"]["point_nav"]
    assert set(row["sides"]) == {"before", "after"}
    assert row["transitions_per_iteration"] == 2 * 4 * 5 * 100              # K · B · D · H
    for side in row["sides"].values():
        assert side["same_transitions"] and side["transitions_per_s"] > 0 and side["median_iteration_ms"] > 0
    assert row["same_w"] is True                          # the same code on both sides ends with the same w
    ratio = row["sides"]["before"]["median_iteration_ms"] / row["sides"]["after"]["median_iteration_ms"]
    assert abs(row["speedup"] - ratio) < 0.01
    assert report["commits"]["before"].split()[0] == report["commits"]["after"].split()[0]
    assert (tmp_path / "before_after.md").read_text().startswith("# The whole training loop before and after")
    after = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
    assert after == worktrees                             # the temporary worktree is gone


def test_before_after_refuses_what_is_not_a_commit(tmp_path):
    proc = _run("--before", "no-such-commit-xyz", "--out", str(tmp_path))
    assert proc.returncode == 2 and "is not a commit of this repository" in proc.stderr
    proc = _run("--before", "HEAD", "--settings", "nope", "--out", str(tmp_path))
    assert proc.returncode == 2 and "unknown setting(s) ['nope']" in proc.stderr


def test_sigterm_removes_the_temporary_worktree(tmp_path):
    import signal
    import time

    worktrees = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
    proc = subprocess.Popen([sys.executable, "benchmarks/before_after.py", "--quick", "--before", "HEAD", "--out",
                             str(tmp_path)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for _ in range(600):                      # until its first training run has started
        listed = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
        if listed != worktrees:
            break
        time.sleep(0.1)
    time.sleep(1)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM
    assert subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout == worktrees
