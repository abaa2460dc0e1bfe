"""``keep_freed_memory`` (memrl_trl/allocator.py): large freed blocks are reused without page faults, and a run's
numbers are the same bit for bit with and without it.

Both checks run in a fresh interpreter: the setting is process-wide and cannot be undone, and this test process
may already have it from an earlier test's run.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, resource, sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path

import torch

from memrl_trl.allocator import keep_freed_memory
from memrl_trl.checkpoint import load_checkpoint
from memrl_trl.cli import compose_config
from memrl_trl.trainer import train


def faults(rounds=8):
    # the median over `rounds` of the minor page faults of allocating, touching and freeing a 48 MB tensor: a
    # stray round that finds its block taken (or reclaimed by the kernel) does not move it
    counts = []
    for _ in range(rounds):
        start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        x = torch.empty(12_000_000)     # above 32 MB, where glibc's own threshold always maps fresh pages
        x.fill_(1.0)
        del x
        counts.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start)
    return sorted(counts)[rounds // 2]


def run(flag):
    out = Path(sys.argv[2]) / flag
    cfg = compose_config("experiment=point_nav", "transitions=null", "iterations=3", "algo.meta_batch_size=3",
                         "env.num_trajectories=4", "tasks.num_eval_tasks=2", "evaluator.episodes=2",
                         "progress=false", f"keep_freed_memory={flag}")
    train(cfg, out)
    return load_checkpoint(out / "checkpoints" / "last.pt")["algo"]["w"]


result = {"before": faults()}
w_off = run("false")
result["after_run_off"] = faults()                  # keep_freed_memory=false must not have set it
w_on = run("true")
faults(2)                                           # the first block under the new threshold comes from the OS once
result["after"] = faults()
result["same_w"] = all(torch.equal(v, w_on[k]) for k, v in w_off.items(True, True))
result["again"] = keep_freed_memory()
print(json.dumps(result))
'''


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="keep_freed_memory acts on glibc's malloc only")
def test_keep_freed_memory_reuses_blocks_and_keeps_the_numbers(tmp_path):
    done = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    # Without the setting every 48 MB block is fresh memory: ~11,700 faults of 4 KiB pages (fewer where the kernel
    # backs them with huge pages). With it the freed block is reused: no fault at all in most rounds.
    assert result["after"] <= max(result["before"] // 10, 100), result
    assert result["after_run_off"] > result["after"], result    # keep_freed_memory=false left malloc alone
    assert result["same_w"], "a run's w changed with keep_freed_memory"
    assert result["again"] is True
