"""Task-parallel training: ``torchrun --nproc_per_node=2 train.py`` ends with the w of ``python train.py`` (bit for
bit), for every meta-algorithm; a process that dies or is stopped ends the job with exit code 4 on the others, a
message and a checkpoint that resumes, and the workers end when the torchrun agent dies."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from memrl_trl import cli
from memrl_trl import peer_watch as peer_watch_module
from memrl_trl.checkpoint import load_checkpoint
from memrl_trl.distributed import PeerWatch, ProcessGroupLost, TaskShard, split
from memrl_trl.trainer import train
from memrl_trl.validation import ConfigError, check_run_config
from tests.helpers import PAPER, ROOT, TINY, assert_close_run, assert_same_run, compose_cfg

TORCHRUN = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]


#: train.py that records each process's exit code in RECORD_DIR/rank<r> (torchrun reports only the job's)
EXIT_RECORDER = ROOT / "tests" / "distributed_exit.py"


def _torchrun(args, cwd, timeout=240):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([*TORCHRUN, str(ROOT / "train.py"), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def test_tasks_are_split_in_contiguous_shares_that_cover_the_batch():
    for total in range(1, 9):
        for n in range(1, total + 1):
            shares = [range(*split(total, n, r)) for r in range(n)]
            assert [s for share in shares for s in share] == list(range(total))
            assert max(map(len, shares)) - min(map(len, shares)) <= 1
    assert [list(range(*split(5, 2, r))) for r in range(2)] == [[0, 1, 2], [3, 4]]
    with pytest.raises(ValueError, match="at most 2 processes"):
        TaskShard(2, rank=0, world_size=3)


def test_one_process_means_are_plain_means_and_gather_is_the_identity():
    shard = TaskShard(3)
    x = torch.tensor([[1.0, 2.0], [3.0, 5.0], [2.0, 2.0]])
    torch.testing.assert_close(shard.mean(x), x.mean(0))
    assert shard.scalar_mean(torch.tensor([1.0, 2.0, 6.0])) == 3.0
    assert torch.equal(shard.gather(x[:, 0]), x[:, 0])
    assert shard.broadcast({"a": 1}) == {"a": 1}
    # a TensorDict of per-task leaves: a non-contiguous one, one larger than a slice, a vector, each the float64 mean
    # rounded once (what the distributed sum gives)
    from tensordict import TensorDict

    gen = torch.Generator().manual_seed(0)
    per_task = TensorDict(a=torch.randn(3, 7, 5, generator=gen).transpose(1, 2),
                          b=torch.randn(3, 300, 300, generator=gen), c=torch.randn(3, generator=gen), batch_size=[3])
    mean = shard.mean(per_task)
    for key in ("a", "b", "c"):
        expected = per_task[key].double().sum(0).div(3).float()
        assert mean[key].shape == per_task[key].shape[1:] and torch.equal(mean[key], expected), key


def test_a_config_that_cannot_be_split_is_refused_before_anything_runs(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(ConfigError, match="cannot be split across the 2 processes"):
        check_run_config(compose_cfg([*TINY, "algo.meta_batch_size=1"]))
    with pytest.raises(ConfigError, match="on_nonfinite=stop"):
        check_run_config(compose_cfg([*TINY, "on_nonfinite=skip"]))
    check_run_config(compose_cfg(TINY))          # B = 2 tasks on 2 processes is fine
    for bad in ("0", "-5", "nan"):
        with pytest.raises(ConfigError, match="dist_timeout"):
            check_run_config(compose_cfg([*TINY, f"dist_timeout={bad}"]))


def test_the_peer_watch_tells_a_lost_process_from_an_interrupted_one_and_waits_for_rank_0(monkeypatch):
    """Two PeerWatches on one in-process store: a process that beats, or that recorded an interrupt, is not lost;
    one that stopped beating without a record is (a SIGKILL), as is one that recorded another outcome."""
    import torch.distributed as dist

    monkeypatch.setattr(peer_watch_module, "BEAT_S", 0.02)
    store = dist.HashStore()
    zero, one = PeerWatch(store, 0, 2, timeout_s=0.3), PeerWatch(store, 1, 2, timeout_s=0.3)
    try:
        assert zero.lost_peer(grace=0.5) is None                      # process 1 beats
        one.close()
        assert zero.lost_peer(grace=0.2) == "process 1 (silent for 0 s)"
        one.record("interrupted")
        assert zero.lost_peer(grace=0.2) is None                       # a signal to the whole job
        one.record("lost")
        assert zero.lost_peer(grace=0.2) == "process 1 (it stopped: lost)"
        # the other ranks wait for rank 0's evaluation, and give up when it stops or goes silent
        zero.post("evaluated/5")
        one.wait_for("evaluated/5", 0)
        checks = []
        with pytest.raises(ProcessGroupLost, match="process 0 has been silent for 0.3 s"):
            zero.close()
            one.wait_for("evaluated/6", 0, check=lambda: checks.append(1))
        assert checks                                                  # signals were checked meanwhile
        zero.record("diverged")
        with pytest.raises(ProcessGroupLost, match=r"process 0 stopped \(diverged\)"):
            one.wait_for("evaluated/6", 0)
    finally:
        zero.close()
        one.close()


def test_the_command_line_of_each_process(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    assert cli._process_args(["iterations=3"]) == ["iterations=3"]
    with pytest.raises(SystemExit, match="cannot run inside a torchrun job"):
        cli._process_args(["-m", "algo.lam=1,2"])
    monkeypatch.setenv("RANK", "1")
    args = cli._process_args(["iterations=3"])
    assert args[0] == "iterations=3" and "hydra.run.dir=." in args and "hydra.output_subdir=null" in args
    assert any("[rank 1]" in a for a in args)


@pytest.mark.slow
def test_two_processes_end_with_the_w_of_one_process_on_the_command_line_and_resume_as_two(tmp_path):
    """``python train.py`` against ``torchrun --nproc_per_node=2 train.py`` (B = 2: one task per process), each run
    for 2 iterations and then resumed to 3 by the same command (under torchrun, rank 0 reads the checkpoint and hands
    it to rank 1); both evaluate at t = 2, the end of their first segment, and at t = 3."""
    args = [*TINY, "eval_interval=3"]
    for iterations in (2, 3):
        proc = subprocess.run([sys.executable, str(ROOT / "train.py"), *args, f"iterations={iterations}",
                               f"hydra.run.dir={tmp_path / 'one'}"], cwd=tmp_path, capture_output=True, text=True,
                              timeout=240)
        assert proc.returncode == 0, proc.stderr[-3000:]
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    for iterations in (2, 3):
        proc = _torchrun([*args, f"iterations={iterations}", f"hydra.run.dir={tmp_path / 'two'}"], cwd)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "resumed from" in proc.stdout + proc.stderr
    assert_same_run(tmp_path / "one", tmp_path / "two")
    assert list(cwd.iterdir()) == []          # rank 1 wrote no run directory or log of its own
    history = json.loads((tmp_path / "two" / "config_history.json").read_text())
    assert [h["processes"] for h in history] == [2, 2]


#: tiny runs of the other families (those of tests/meta/test_every_family.py): random resets from the streams (the
#: MuJoCo seeds), early ends and partial resets (point navigation's goal radius, Ant's healthy termination)
FAMILIES = {
    "point_nav": ["experiment=point_nav", "transitions=null",
                  "algo.meta_batch_size=3", "env.num_trajectories=4", "env.horizon=8",
                  "tasks.num_eval_tasks=3", "policy.hidden=8", "evaluator.episodes=4", "inner.steps=2"],
    "cheetah_vel": ["experiment=cheetah_vel", "transitions=null",
                    "algo.meta_batch_size=3", "env.num_trajectories=2", "env.horizon=8",
                    "tasks.num_eval_tasks=2", "policy.hidden=8", "evaluator.episodes=2", "inner.steps=2"],
    "ant_dir": ["env=ant_dir", "tasks=direction", "policy=gaussian_mlp", "evaluator=sampled",
                "sampler_backend=collector", "algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=8",
                "policy.hidden=8", "+env.healthy_z_range=[0.2,0.75]", "estimator.normalize_advantages=true",
                "evaluator.episodes=2", "inner.steps=2"],
}


@pytest.mark.slow
def test_every_algorithm_and_family_ends_with_the_w_of_one_process_when_split(tmp_path):
    """B = 3 splits 2 + 1, so the per-task sums are grouped differently from one process's: every algorithm on the
    grid, and MEMRL on point navigation, HalfCheetah-Vel and Ant-Dir, in one torchrun job
    (tests/distributed_worker.py), against train() in this process."""
    base = [PAPER, *TINY, "iterations=3", "eval_interval=3", "logger=csv"]
    cases = {algo: [*base, f"algo={algo}", "algo.meta_batch_size=3"]
             for algo in ("memrl", "maml", "fomaml", "reptile", "multitask")}
    cases.update({family: [*base, *overrides] for family, overrides in FAMILIES.items()})
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([*TORCHRUN, str(ROOT / "tests" / "distributed_worker.py"), str(tmp_path / "two"),
                           json.dumps(cases)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for name, overrides in cases.items():
        train(compose_cfg(overrides), tmp_path / "one" / name)
        # Ant's 27-dim observations put task 1's block of the [2, 2, 27] batch at an unaligned offset in one
        # process and at an aligned one alone in rank 1, and the BLAS rounds those differently on some CPUs
        # (AMD EPYC: one ulp); every other case is bit-identical
        same = assert_close_run if name == "ant_dir" else assert_same_run
        same(tmp_path / "one" / name, tmp_path / "two" / name)


def _worker_pids(agent: subprocess.Popen) -> dict[int, int]:
    """rank -> pid of the processes torchrun started."""
    out = {}
    for child in Path(f"/proc/{agent.pid}/task/{agent.pid}/children").read_text().split():
        env = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
        rank = [e for e in env if e.startswith(b"RANK=")]
        if rank:
            out[int(rank[0][5:])] = int(child)
    return out


def _start_job(tmp_path, args, iteration: int):
    """A torchrun job of 2 processes through :data:`EXIT_RECORDER`, once its checkpoint holds ``iteration``:
    (the agent, the run dir, the records' dir, rank -> worker pid)."""
    run, records = tmp_path / "run", tmp_path / "exit_codes"
    records.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    agent = subprocess.Popen([*TORCHRUN, str(EXIT_RECORDER), str(records), *args, f"hydra.run.dir={run}"],
                             cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
    ckpt = run / "checkpoints" / "last.pt"
    deadline = time.time() + 120
    while time.time() < deadline and not (ckpt.exists() and load_checkpoint(ckpt)["iteration"] >= iteration):
        assert agent.poll() is None, agent.stdout.read()[-3000:]
        time.sleep(0.05)
    assert ckpt.exists(), "the job saved no checkpoint"
    return agent, run, records, _worker_pids(agent)


def _end_job(agent) -> None:
    """Kill what is left of a job (its process group: the agent and its workers)."""
    try:
        os.killpg(agent.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    agent.wait(10)


def _exit_codes(records: Path) -> dict[int, int]:
    return {int(f.name[4:]): int(f.read_text()) for f in records.iterdir()}


def _running(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie that no one reaps does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state not in ("Z", "X")


@pytest.mark.slow
def test_a_killed_process_ends_the_job_with_a_message_and_a_checkpoint_that_resumes(tmp_path):
    """SIGKILL on rank 1: rank 0 exits with 4 (not 143, although torchrun then sends it SIGTERM), and torchrun
    with 1, reporting rank 0's 4."""
    args = [*TINY, "iterations=40", "eval_interval=100", "checkpoint_interval=1"]
    agent, run, records, pids = _start_job(tmp_path, args, 3)
    ckpt = run / "checkpoints" / "last.pt"
    try:
        os.kill(pids[1], signal.SIGKILL)
        output, _ = agent.communicate(timeout=120)
    finally:
        _end_job(agent)
    assert agent.returncode == 1, output[-3000:]                        # torchrun's code when a worker failed
    assert _exit_codes(records) == {0: cli.EXIT_LOST}, output[-3000:]
    assert "exitcode  : 4 (pid" in output                              # torchrun's report names rank 0's code
    saved = load_checkpoint(ckpt)["iteration"]
    assert 3 <= saved < 40
    assert "lost the others of this job" in output or "lost process 1" in output, output[-3000:]
    assert f"holds iteration {saved}" in output, output[-3000:]
    # the same command resumes it, here with one process, and ends with the w of an uninterrupted run
    proc = subprocess.run([sys.executable, str(ROOT / "train.py"), *args, f"hydra.run.dir={run}"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"resumed from {ckpt} at iteration {saved}" in proc.stdout + proc.stderr
    uninterrupted = tmp_path / "uninterrupted"
    train(compose_cfg(args), uninterrupted)
    assert_same_run(uninterrupted, run)       # w, the evaluations and the metrics, each step logged once


@pytest.mark.slow
def test_a_stopped_process_ends_the_job_after_dist_timeout_with_exit_4_and_the_checkpoint(tmp_path):
    """SIGSTOP on rank 1 (a hung process: it neither dies nor answers): rank 0's collective gives up after
    dist_timeout = 5 s and it exits with 4, its checkpoint intact; continued, rank 1 exits with 4 too."""
    args = [*TINY, "iterations=100000", "eval_interval=100000", "checkpoint_interval=1", "dist_timeout=5"]
    agent, run, records, pids = _start_job(tmp_path, args, 1)
    try:
        os.kill(pids[1], signal.SIGSTOP)
        stopped = time.monotonic()
        while not (records / "rank0").exists():
            assert time.monotonic() - stopped < 30, "rank 0 did not end within 30 s of dist_timeout = 5 s"
            time.sleep(0.05)
        waited = time.monotonic() - stopped
        os.kill(pids[1], signal.SIGCONT)        # else torchrun waits 30 s before it sends SIGKILL
        output, _ = agent.communicate(timeout=60)
    finally:
        _end_job(agent)
    assert 4 <= waited < 30
    assert agent.returncode == 1, output[-3000:]
    assert _exit_codes(records) == {0: cli.EXIT_LOST, 1: cli.EXIT_LOST}, output[-3000:]
    saved = load_checkpoint(run / "checkpoints" / "last.pt")["iteration"]
    assert saved >= 1
    assert f"holds iteration {saved}" in output, output[-3000:]


@pytest.mark.slow
def test_killing_the_torchrun_agent_ends_its_workers_with_the_checkpoint(tmp_path):
    """SIGKILL on torchrun itself: its workers notice that their parent is gone and stop within seconds (exit 4,
    rank 0 saving the last complete iteration) instead of training on to the end."""
    args = [*TINY, "iterations=100000", "eval_interval=100000", "checkpoint_interval=1"]
    agent, run, records, pids = _start_job(tmp_path, args, 1)
    try:
        os.kill(agent.pid, signal.SIGKILL)
        killed = time.monotonic()
        while any(_running(pid) for pid in pids.values()):
            assert time.monotonic() - killed < 30, "the workers still run 30 s after their agent died"
            time.sleep(0.05)
        output = agent.stdout.read()
    finally:
        _end_job(agent)
    assert _exit_codes(records) == {0: cli.EXIT_LOST, 1: cli.EXIT_LOST}, output[-3000:]
    saved = load_checkpoint(run / "checkpoints" / "last.pt")["iteration"]
    assert saved >= 1 and not (run / "summary.json").exists()
    assert "lost the torchrun agent" in output and f"holds iteration {saved}" in output, output[-3000:]


@pytest.mark.slow
def test_sigterm_to_torchrun_stops_every_process_with_143_and_the_checkpoint(tmp_path):
    """SIGTERM on torchrun (you, or SLURM, stopping the job): torchrun forwards it to its workers, which all find
    that no other process was lost (each beats, or recorded its own interrupt) and exit with 143, not 4."""
    args = [*TINY, "iterations=100000", "eval_interval=100000", "checkpoint_interval=1"]
    agent, run, records, _ = _start_job(tmp_path, args, 1)
    try:
        os.kill(agent.pid, signal.SIGTERM)
        output, _ = agent.communicate(timeout=60)
    finally:
        _end_job(agent)
    assert _exit_codes(records) == {0: 143, 1: 143}, output[-3000:]
    saved = load_checkpoint(run / "checkpoints" / "last.pt")["iteration"]
    assert f"SIGTERM received: saved iteration {saved}" in output, output[-3000:]
