"""Faults injected as a user meets them: interrupts, divergence, corrupt or foreign checkpoints, concurrent runs
and bad input. Each case asserts the exit code (or the exception), that the message names the field, and that
nothing was written or that what was written is intact.

Signal and concurrency cases run ``train.py``'s ``main`` in real child processes (forked from this one, so that
they skip the seconds of imports a fresh interpreter takes) and send them real signals at random moments.
"""

import json
import multiprocessing
import os
import random
import re
import runpy
import shutil
import signal
import socket
import stat
import sys
import time
from pathlib import Path

import pytest
import torch

from memrl_trl import build as build_module
from memrl_trl import trainer
from memrl_trl.adaptation.proximal import ProximalAscent
from memrl_trl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from memrl_trl.evaluate import evaluate_run, parse_overrides
from memrl_trl.interrupts import RunInterrupted
from memrl_trl.meta import MEMRL
from memrl_trl.rundir import write_json
from memrl_trl.validation import ConfigError, NonFiniteError
from tests.helpers import ROOT, TINY, compose_cfg, without_wall_times

FORK = multiprocessing.get_context("fork")
#: a tiny run that goes on until it is stopped: evaluations only at t = 0 (and at the end), a checkpoint each step
SIGNAL_BASE = ["experiment=paper", "eval_interval=1000", "checkpoint_interval=1", "progress=false",
               "env.num_trajectories=3", "env.horizon=6", "policy.hidden=8", "inner.steps=2"]
EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}


def _strict_json(path: Path):
    """The file's JSON; fails on the NaN / Infinity tokens that Python writes by default but JSON does not have."""
    def refuse(token):
        raise AssertionError(f"{path} holds the non-JSON token {token}")
    return json.loads(path.read_text(), parse_constant=refuse)


def _steps(run: Path, name: str = "train/adapted_return") -> list[int]:
    return [int(r.split(",")[0]) for r in (run / "metrics" / "scalars" / f"{name}.csv").read_text().splitlines()]


def _ckpt(run: Path) -> Path:
    return run / "checkpoints" / "last.pt"


def _tmp_files(run: Path) -> list[Path]:
    return [f for f in run.rglob("*.tmp")]


# ---------------------------------------------------------------------------------------------------------------
# child processes: train.py's main, or the evaluate CLI, with a real pid, real signals and a real exit code


def _child(argv: list[str], log_path: str, module: str | None) -> None:
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    sys.stdout = sys.stderr = os.fdopen(os.dup(1), "w", buffering=1)
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    os.chdir(ROOT)
    sys.argv = argv
    if module is None:
        runpy.run_path(str(ROOT / "train.py"), run_name="__main__")
    else:
        runpy.run_module(module, run_name="__main__")


def _spawn(args: list[str], log_path: Path, module: str | None = None):
    argv = ["train.py" if module is None else module, *args]
    proc = FORK.Process(target=_child, args=(argv, str(log_path), module), daemon=True)
    proc.start()
    return proc


def _train_py(args: list[str], log_path: Path, timeout: float = 60) -> tuple[int, str]:
    proc = _spawn(args, log_path)
    proc.join(timeout)
    assert proc.exitcode is not None, f"train.py {args} did not end within {timeout}s"
    return proc.exitcode, log_path.read_text()


def _wait_for(path: Path, proc, timeout: float = 60) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert proc.is_alive(), f"the run ended (exit code {proc.exitcode}) before writing {path}"
        assert time.monotonic() < end, f"{path} did not appear within {timeout}s"
        time.sleep(0.02)


def _interrupt_and_resume(tmp_path: Path, sig: int, seed: int) -> tuple[Path, int]:
    """Start a long run, send ``sig`` at a random moment, check what it left, resume it 2 iterations further and
    check the result against an uninterrupted run of the same length: w bit for bit, every metric row once."""
    run, log_path = tmp_path / "run", tmp_path / "run.log"
    proc = _spawn([*SIGNAL_BASE, "iterations=100000", f"hydra.run.dir={run}"], log_path)
    _wait_for(_ckpt(run), proc)               # the t = 0 checkpoint: the run is in its iterations now
    time.sleep(random.Random(seed).uniform(0.0, 0.4))
    os.kill(proc.pid, sig)
    proc.join(30)
    text = log_path.read_text()
    if sig == signal.SIGKILL:
        assert proc.exitcode == -signal.SIGKILL
        saved = load_checkpoint(_ckpt(run))["iteration"]
    else:
        assert proc.exitcode == EXIT[sig], text[-3000:]
        name = signal.Signals(sig).name
        found = re.search(rf"{name} received: saved iteration (\d+) to {re.escape(str(_ckpt(run)))}", text)
        assert found, text[-3000:]
        saved = int(found.group(1))
        assert load_checkpoint(_ckpt(run))["iteration"] == saved
        assert not _tmp_files(run)
        assert "Traceback" not in text
    logged = _steps(run)
    assert len(logged) == len(set(logged)) and set(logged) <= set(range(1, saved + 2))

    total = saved + 2
    resumed = trainer.train(compose_cfg([*SIGNAL_BASE, f"iterations={total}"]), run)
    reference = trainer.train(compose_cfg([*SIGNAL_BASE, f"iterations={total}"]), tmp_path / "reference")
    w_ref = load_checkpoint(_ckpt(tmp_path / "reference"))["algo"]["w"]
    assert (load_checkpoint(_ckpt(run))["algo"]["w"] == w_ref).all()
    assert _steps(run) == list(range(1, total + 1))
    for name in ("train/adapted_return", "train/meta_grad_norm"):
        assert (run / "metrics/scalars" / f"{name}.csv").read_text() == \
            (tmp_path / "reference/metrics/scalars" / f"{name}.csv").read_text()
    assert without_wall_times(resumed) == without_wall_times(reference)
    segments = _strict_json(run / "config_history.json")
    assert [s["segment"] for s in segments] == [0, 1] and segments[1]["iteration"] == saved
    assert segments[1]["changed"] == {"iterations": {"from": 100000, "to": total}}
    assert not _tmp_files(run)
    return run, saved


# ---------------------------------------------------------------------------------------------------------------
# 1. interrupts


@pytest.mark.parametrize("sig, seed", [(signal.SIGINT, 0), (signal.SIGINT, 1), (signal.SIGTERM, 2)],
                         ids=["sigint-a", "sigint-b", "sigterm"])
@pytest.mark.slow
def test_a_signal_at_a_random_moment_saves_the_last_complete_iteration_and_resume_is_exact(tmp_path, sig, seed):
    _interrupt_and_resume(tmp_path, sig, seed)


@pytest.mark.slow
def test_sigkill_at_a_random_moment_resumes_exactly_and_leaves_no_temp_file(tmp_path):
    _interrupt_and_resume(tmp_path, signal.SIGKILL, 3)


@pytest.fixture
def signal_in_forward(monkeypatch):
    """Send ``count`` real SIGINTs to this process from inside the policy's forward at its ``n``-th call, i.e.
    inside a ``params.to_module(...)`` block (sampling, the policy-gradient loss, the exact model)."""
    def arm(n: int, count: int = 1):
        build_policy = build_module.build_policy
        calls = {"n": 0}

        def hook(module, args):
            calls["n"] += 1
            if calls["n"] == n:
                for _ in range(count):
                    os.kill(os.getpid(), signal.SIGINT)

        def built(*a, **k):
            policy = build_policy(*a, **k)
            policy.register_forward_pre_hook(hook)
            return policy

        monkeypatch.setattr(build_module, "build_policy", built)
    return arm


@pytest.mark.parametrize("exact, count", [(False, 1), (True, 1), (False, 2)],
                         ids=["sampling-to_module", "exact-to_module", "second-signal-stops-at-once"])
@pytest.mark.slow
def test_sigint_inside_a_functional_parameter_block_saves(tmp_path, signal_in_forward, exact, count):
    signal_in_forward(n=120, count=count)
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(RunInterrupted) as info:
        # the collector calls the policy module inside to_module (the direct sampler binds θ into a frozen closure
        # and calls no module hook)
        trainer.train(compose_cfg([*TINY, "iterations=50", "eval_interval=100", f"exact={str(exact).lower()}",
                                   "sampler_backend=collector"]), tmp_path)
    assert info.value.exit_code == 130 and isinstance(info.value, KeyboardInterrupt)
    state = load_checkpoint(_ckpt(tmp_path))
    assert state["iteration"] == info.value.iteration and state["iteration"] < 50
    assert all(torch.isfinite(v).all() for v in state["algo"]["w"].values(True, True))
    assert signal.getsignal(signal.SIGINT) is before            # the handlers are given back


# ---------------------------------------------------------------------------------------------------------------
# 2. run directories


@pytest.mark.slow
def test_a_second_run_in_the_same_dir_is_refused_at_once_naming_the_holder(tmp_path):
    run = tmp_path / "run"
    first = _spawn([*SIGNAL_BASE, "iterations=100000", f"hydra.run.dir={run}"], tmp_path / "first.log")
    _wait_for(_ckpt(run), first)
    code, text = _train_py([*SIGNAL_BASE, "iterations=100000", f"hydra.run.dir={run}"], tmp_path / "second.log")
    assert first.is_alive()
    assert code == 2
    assert re.search(rf"{re.escape(str(run))} is in use by pid {first.pid} on host {re.escape(socket.gethostname())}",
                     text), text[-2000:]
    os.kill(first.pid, signal.SIGTERM)
    first.join(30)
    assert first.exitcode == 143
    steps = _steps(run)
    assert steps == list(range(1, len(steps) + 1))       # one writer: no row twice
    assert load_checkpoint(_ckpt(run))["iteration"] in (len(steps), len(steps) - 1)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    """A complete tiny run (3 iterations)."""
    out = tmp_path_factory.mktemp("good")
    summary = trainer.train(compose_cfg(TINY), out)
    return out, summary


def _copy(good_run, dest: Path) -> Path:
    shutil.copytree(good_run[0], dest)
    return dest


@pytest.mark.slow
def test_resume_false_archives_the_old_run_and_starts_clean(good_run, tmp_path, caplog):
    run = _copy(good_run, tmp_path / "run")
    old = _ckpt(run).read_bytes()
    (run / "eval").mkdir()
    (run / "eval" / "adaptation_curve.json").write_text("{}")      # what python -m memrl_trl.evaluate RUN wrote
    trainer.train(compose_cfg([*TINY, "resume=false", "seed=1"]), run)
    (archive,) = (run / "previous").iterdir()
    assert re.search(rf"fresh start in {re.escape(str(run))}.*moved its checkpoints, metrics.* to "
                     rf"{re.escape(str(archive))}", caplog.text)
    assert (archive / "checkpoints" / "last.pt").read_bytes() == old
    assert (archive / "eval" / "adaptation_curve.json").read_text() == "{}" and not (run / "eval").exists()
    assert _steps(archive) == [1, 2, 3] and _steps(run) == [1, 2, 3]
    assert load_checkpoint(_ckpt(run))["config"]["seed"] == 1


@pytest.mark.slow
def test_a_fresh_start_over_leftover_metrics_logs_each_step_once(tmp_path):
    """A run killed before its first checkpoint left metrics behind; the next start must not append to them."""
    leftovers = tmp_path / "metrics" / "scalars" / "train"
    leftovers.mkdir(parents=True)
    (leftovers / "adapted_return.csv").write_text("1,0.5\n2,0.25\n")
    trainer.train(compose_cfg(TINY), tmp_path)
    assert _steps(tmp_path) == [1, 2, 3]
    assert (tmp_path / "previous").is_dir()


@pytest.mark.slow
def test_resumed_wall_time_is_the_total_and_the_config_history_records_every_segment(tmp_path, monkeypatch):
    step = MEMRL.step
    calls = {"n": 0}

    def interrupted(self, sampler):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return step(self, sampler)

    monkeypatch.setattr(MEMRL, "step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        trainer.train(compose_cfg([*TINY, "iterations=4"]), tmp_path)
    first = load_checkpoint(_ckpt(tmp_path))
    assert first["iteration"] == 2 and first["wall_time_s"] > 0
    monkeypatch.setattr(MEMRL, "step", step)
    t0 = time.perf_counter()
    summary = trainer.train(compose_cfg([*TINY, "iterations=4", "algo.lam=1.5", "seed=1"]), tmp_path)
    segment = time.perf_counter() - t0
    assert first["wall_time_s"] < summary["wall_time_s"] <= first["wall_time_s"] + segment
    history = _strict_json(tmp_path / "config_history.json")
    assert history[0]["config"]["algo"]["lam"] == 2.0 and history[0]["iteration"] == 0
    assert history[1]["iteration"] == 2
    assert history[1]["changed"] == {"algo.lam": {"from": 2.0, "to": 1.5}, "seed": {"from": 0, "to": 1}}
    assert load_checkpoint(_ckpt(tmp_path))["config_history"] == history


@pytest.mark.slow
def test_stale_temp_files_are_removed_and_files_have_ordinary_permissions(good_run, tmp_path):
    run = _copy(good_run, tmp_path / "run")
    stale = [run / "checkpoints" / "last.ptx1y2.tmp", run / ".summary.json.abc.tmp",
             run / "metrics" / "scalars" / "train" / ".adapted_return.csv.q.tmp"]
    for f in stale:
        f.write_bytes(b"")                                  # what SIGKILL during a write leaves
    trainer.train(compose_cfg([*TINY, "iterations=4"]), run)
    assert not _tmp_files(run)
    mode = 0o666 & ~_umask()
    for f in (_ckpt(run), run / "summary.json", run / "eval_history.json", run / "config_history.json"):
        assert stat.S_IMODE(f.stat().st_mode) == mode, f
    assert _steps(run) == [1, 2, 3, 4]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# ---------------------------------------------------------------------------------------------------------------
# 3. checkpoints that cannot be resumed from: refused with the file, what is wrong and the fix; nothing changes


def _truncated(path: Path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _empty(path: Path):
    path.write_bytes(b"")


def _corrupt(path: Path):
    data = bytearray(path.read_bytes())
    start = data.find(b"data.pkl") + 200               # inside the pickle's compressed-or-stored bytes
    data[start:start + 64] = bytes(64)
    path.write_bytes(bytes(data))


def _flipped_weights(path: Path):
    """One tensor's bytes changed in place (a bad disk, a bad copy): torch.load alone would read it as weights."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = max((i for i in archive.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
        raw = archive.fp
        raw.seek(info.header_offset + 26)
        name_len, extra_len = (int.from_bytes(raw.read(2), "little") for _ in range(2))
        start = info.header_offset + 30 + name_len + extra_len
    data = bytearray(path.read_bytes())
    data[start + 8] ^= 0xFF
    path.write_bytes(bytes(data))


def _foreign(path: Path):
    save_checkpoint({"weights": torch.zeros(3)}, path)


CHECKPOINT_CASES = {
    "truncated": (_truncated, [], r"is not a checkpoint written by memrl-trl, or is truncated"),
    "empty": (_empty, [], r"is empty \(0 bytes\)"),
    "corrupt_pickle": (_corrupt, [], r"is corrupt or truncated \(archive/data\.pkl: Bad CRC-32"),
    "corrupt_weights": (_flipped_weights, [], r"is corrupt or truncated \(the checksum of its member archive/data/\d+ "
                                              r"does not match its bytes\)"),
    "foreign": (_foreign, [], r"is not a memrl-trl run checkpoint \(no integer 'iteration'; no 'algo' entry"),
    "other_policy_width": (None, ["policy.hidden=16"],
                           r"does not fit this run's policy: w\[module\.0\.module\.net\.0\.bias\] has shape \[8\] in "
                           r"the checkpoint but \[16\] in this config \(config values changed since it was written: "
                           r"policy\.hidden: 8 -> 16\)"),
}


@pytest.mark.parametrize("case", sorted(CHECKPOINT_CASES))
def test_a_checkpoint_that_cannot_be_resumed_is_refused_and_left_alone(good_run, tmp_path, case):
    damage, overrides, match = CHECKPOINT_CASES[case]
    run = _copy(good_run, tmp_path / "run")
    if damage is not None:
        damage(_ckpt(run))
    before = {f: f.read_bytes() for f in run.rglob("*") if f.is_file() and f.name != ".memrl.lock"}
    with pytest.raises(CheckpointError, match=rf"{re.escape(str(_ckpt(run)))} .*{match}.*resume=false or another "
                                              rf"hydra\.run\.dir"):
        trainer.train(compose_cfg([*TINY, "iterations=5", *overrides]), run)
    after = {f: f.read_bytes() for f in run.rglob("*") if f.is_file() and f.name != ".memrl.lock"}
    assert after == before


# ---------------------------------------------------------------------------------------------------------------
# 4. divergence


def test_a_diverging_inner_step_stops_at_the_first_evaluation_and_saves_nothing(tmp_path):
    with pytest.raises(NonFiniteError, match=r"the evaluation at iteration 0: .*not finite.*inner\.beta=1e\+30.*"
                                             r"nothing was saved"):
        trainer.train(compose_cfg([*TINY, "inner.beta=1e30"]), tmp_path)
    assert not _ckpt(tmp_path).exists() and not (tmp_path / "summary.json").exists()


def test_a_diverging_meta_step_stops_and_keeps_the_last_finite_iteration(tmp_path):
    with pytest.raises(NonFiniteError, match=r"iteration 1: w \(the meta-parameters\) is not finite .*"
                                             r"algo\.alpha=1e\+30.*holds iteration 0, the last finite state.*"
                                             r"on_nonfinite=skip"):
        trainer.train(compose_cfg([*TINY, "algo=fomaml", "algo.alpha=1e30"]), tmp_path)
    state = load_checkpoint(_ckpt(tmp_path))
    assert state["iteration"] == 0 and all(torch.isfinite(v).all() for v in state["algo"]["w"].values(True, True))


def _nan_at(monkeypatch, call: int, run: Path | None = None) -> dict:
    """Put a NaN into w at the end of the ``call``-th meta-step; keeps the checkpoint's bytes as they were then."""
    step = MEMRL.step
    calls, seen = {"n": 0}, {}

    def poisoned(self, sampler):
        calls["n"] += 1
        if calls["n"] == call and run is not None:
            seen["before"] = _ckpt(run).read_bytes()
        out = step(self, sampler)
        if calls["n"] == call:
            with torch.no_grad():
                next(iter(self.w.values(True, True))).view(-1)[0] = float("nan")
        return out

    monkeypatch.setattr(MEMRL, "step", poisoned)
    return seen


def test_nan_in_w_never_overwrites_the_last_good_checkpoint(tmp_path, monkeypatch):
    seen = _nan_at(monkeypatch, 3, tmp_path)
    with pytest.raises(NonFiniteError, match=r"iteration 3: w \(the meta-parameters\) is not finite \(module\.0\.module"
                                             r"\.net\.0\.weight: 1 NaN\)\. Likely cause: the meta step size "
                                             r"algo\.alpha=0\.1.*holds iteration 2, the last finite state"):
        trainer.train(compose_cfg([*TINY, "iterations=5"]), tmp_path)
    assert _ckpt(tmp_path).read_bytes() == seen["before"]
    assert load_checkpoint(_ckpt(tmp_path))["iteration"] == 2
    assert not (tmp_path / "summary.json").exists()
    assert _steps(tmp_path) == [1, 2]


@pytest.mark.slow
def test_on_nonfinite_skip_drops_the_iteration_and_goes_on(tmp_path, monkeypatch):
    _nan_at(monkeypatch, 2)
    summary = trainer.train(compose_cfg([*TINY, "on_nonfinite=skip"]), tmp_path)
    assert summary["skipped_iterations"] == [2] and summary["iterations"] == 3
    assert _steps(tmp_path) == [1, 3] and _steps(tmp_path, "train/skipped_nonfinite") == [2]
    assert all(torch.isfinite(v).all() for v in load_checkpoint(_ckpt(tmp_path))["algo"]["w"].values(True, True))
    assert _strict_json(tmp_path / "summary.json")["skipped_iterations"] == [2]


def test_skip_gives_up_after_five_non_finite_iterations_in_a_row(tmp_path):
    with pytest.raises(NonFiniteError, match=r"iteration 5: .*5th non-finite iteration in a row; on_nonfinite=skip "
                                             r"gives up after 5"):
        trainer.train(compose_cfg([*TINY, "iterations=8", "algo=fomaml", "algo.alpha=1e30", "on_nonfinite=skip"]),
                      tmp_path)
    assert load_checkpoint(_ckpt(tmp_path))["iteration"] == 4


def test_the_nu_rule_does_not_read_a_nan_gradient_norm_as_converged():
    w = torch.zeros(2, 3)
    from tensordict import TensorDict

    theta0 = TensorDict({"x": w}, batch_size=[2])

    def objective(theta):       # -F̃ with a gradient that is NaN for task 1 from the first inner step on
        x = theta["x"]
        scale = torch.tensor([1.0, float("nan")]).view(2, 1)
        return TensorDict(loss_objective=(x * scale).sum() + (x - 1).pow(2).sum(), batch_size=[])

    with pytest.raises(NonFiniteError, match=r"‖∇F̃_i\(θ\^0\)‖ is not finite \(nan\) for task\(s\) \[1\] at θ\^0 = w"):
        ProximalAscent(steps=3, beta=0.1, nu=0.5).solve(theta0, objective)


def test_json_outputs_never_hold_nan_tokens(tmp_path, good_run):
    write_json(tmp_path / "x.json", {"a": float("nan"), "b": [1.0, float("inf")]})
    assert _strict_json(tmp_path / "x.json") == {"a": None, "b": [1.0, None]}
    for name in ("summary.json", "eval_history.json", "config_history.json"):
        _strict_json(good_run[0] / name)


# ---------------------------------------------------------------------------------------------------------------
# 5. bad input: refused before anything is computed or written, naming the key and the allowed range


BAD_INPUT = {
    "inner.beta=inf": r"inner\.beta \(the inner step size β\) must be a finite number; got inf",
    "inner.beta=nan": r"inner\.beta \(the inner step size β\) must be a finite number; got nan",
    "inner.steps=inf": r"inner\.steps \(K\) must be an integer >= 1; got inf",
    "inner.nu=-1": r"inner\.nu \(the stopping tolerance ν\) must be >= 0",
    "num_threads=0": r"num_threads must be an integer >= 1; got 0",
    "seed=-1": r"seed must be an integer in \[0, 2147483647\]; got -1",
    "seed=abc": r"seed must be an integer in \[0, 2147483647\]; got 'abc'",
    "iterations=abc": r"iterations must be an integer >= 1; got 'abc'",
    "eval_interval=0": r"eval_interval must be an integer >= 1; got 0",
    "gamma=1.5": r"gamma must be in \(0, 1\]; got 1\.5",
    "device=tpu": r"device must be cpu, cuda or cuda:<index>; got 'tpu'",
    "algo.meta_batch_size=0": r"algo\.meta_batch_size \(B\) must be an integer >= 1; got 0",
    "algo.alpha=inf": r"algo\.alpha must be a finite number; got inf",
    "on_nonfinite=ignore": r"on_nonfinite must be one of stop, skip; got 'ignore'",
    "resume=maybe": r"resume must be true or false; got 'maybe'",
}


@pytest.mark.parametrize("override", sorted(BAD_INPUT))
def test_bad_input_is_refused_before_anything_is_written(tmp_path, override):
    out = tmp_path / "run"
    with pytest.raises(ConfigError, match=BAD_INPUT[override]):
        trainer.train(compose_cfg([*TINY, override]), out)
    assert not out.exists()


def test_a_meta_batch_larger_than_the_task_pool_is_refused_before_the_first_evaluation(tmp_path):
    with pytest.raises(ValueError, match=r"algo\.meta_batch_size=4 exceeds the 3 training tasks.*\[1, 3\]"):
        trainer.train(compose_cfg([*TINY, "algo.meta_batch_size=4"]), tmp_path)
    assert [f.name for f in tmp_path.iterdir()] == [".memrl.lock"]


def test_train_py_exit_codes_for_refused_and_diverging_runs(tmp_path):
    code, text = _train_py([*TINY, "iterations=abc", f"hydra.run.dir={tmp_path / 'a'}"], tmp_path / "a.log")
    assert code == 2 and re.search(r"iterations must be an integer >= 1; got 'abc'", text), text[-2000:]
    assert not (tmp_path / "a" / "checkpoints").exists() and not (tmp_path / "a" / "metrics").exists()
    code, text = _train_py([*TINY, "inner.beta=1e30", f"hydra.run.dir={tmp_path / 'b'}"], tmp_path / "b.log")
    assert code == 3 and re.search(r"the evaluation at iteration 0: .*inner\.beta=1e\+30", text), text[-2000:]
    assert not _ckpt(tmp_path / "b").exists() and not (tmp_path / "b" / "summary.json").exists()


def test_the_evaluate_cli_refuses_unknown_keys_and_bad_options(good_run, tmp_path):
    run = good_run[0]
    with pytest.raises(ValueError, match=r"tasks\.num_eval_taks: the run's config has no such key .*keys under tasks: "
                                         r"_target_, goal.*\+tasks\.num_eval_taks=2"):
        evaluate_run(run, ["tasks.num_eval_taks=2", f"eval.out={tmp_path}"])
    with pytest.raises(ValueError, match=r"eval\.max_steps must be an integer; got 'abc'"):
        parse_overrides(["eval.max_steps=abc"])
    assert not any(tmp_path.iterdir())
    proc = _spawn([str(run), "force_add=1", f"eval.out={tmp_path / 'cli'}"], tmp_path / "cli.log",
                  module="memrl_trl.evaluate")
    proc.join(60)
    assert proc.exitcode == 2                   # refused input, as train.py's
    assert re.search(r"error: force_add: the run's config has no such key", (tmp_path / "cli.log").read_text())
    assert not (tmp_path / "cli").exists()


def test_the_evaluate_log_does_not_call_a_step_before_k_K_by_that_name(good_run, tmp_path, caplog):
    caplog.set_level("INFO", logger="memrl_trl.evaluate")
    evaluate_run(good_run[0], ["eval.max_steps=1", "eval.repeats=1", f"eval.out={tmp_path}"])
    line = next(r.getMessage() for r in caplog.records if "adaptation curve" in r.getMessage())
    assert "k=K=" not in line and re.search(r"at k=1 \(eval\.max_steps is below the K=2 steps of training\)", line)


def test_mamls_own_inner_loop_does_not_read_a_nan_gradient_norm_as_converged():
    from memrl_trl.adaptation.sampling import TrajectorySampler

    parts = trainer.build(compose_cfg([*TINY, "algo=maml", "inner.nu=0.5"]))
    algo = parts.algo
    with torch.no_grad():
        next(iter(algo.w.values(True, True))).view(-1)[0] = float("nan")
    sampler = TrajectorySampler(parts.train_env, parts.policy)    # the trainer's sampler would refuse first
    sampler.set_tasks(parts.tasks.sample(algo.meta_batch_size, generator=parts.task_rng))
    with pytest.raises(NonFiniteError, match=r"inner gradient norm ‖∇F̃_i\(θ\^0\)‖ is not finite"):
        algo.step(sampler)


# ---------------------------------------------------------------------------------------------------------------
# 6. the command line: every refusal exits 2 with a message naming the field, and leaves an existing run dir, its
#    .hydra/ record and train.log included, byte for byte as it was


def _hashes(run: Path) -> dict[str, str]:
    """A digest of every file under ``run`` (the lock file included), by relative path."""
    import hashlib

    return {str(f.relative_to(run)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(run.rglob("*")) if f.is_file()}


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """A complete tiny run made by train.py (so it holds .hydra/ and train.log): 3 iterations."""
    base = tmp_path_factory.mktemp("cli")
    code, text = _train_py([*TINY, f"hydra.run.dir={base / 'run'}"], base / "run.log")
    assert code == 0, text[-3000:]
    return base / "run"


def _nan_in_checkpoint(run: Path) -> None:
    state = load_checkpoint(_ckpt(run))
    with torch.no_grad():
        next(iter(state["algo"]["w"].values(True, True))).view(-1)[0] = float("nan")
    save_checkpoint(state, _ckpt(run))


def _checkpoint_is_a_folder(run: Path) -> None:
    _ckpt(run).unlink()
    _ckpt(run).mkdir()


#: (overrides replacing or added to TINY, damage to the run dir first, what the message must say); all exit with 2
CLI_REFUSALS = {
    "bad-value": (["inner.beta=-1"], None, r"inner\.beta \(the inner step size β\) must be > 0; got -1"),
    "unknown-key": (["algo.lamda=1"], None, r"Key 'lamda' is not in struct\s+full_key: algo\.lamda"),
    "unknown-key-of-option": (["evaluator.episodes=0"], None, r"full_key: evaluator\.episodes"),
    "unknown-algo-option": (["algo=memrll"], None, r"In 'config': Could not find 'algo/memrll'"),
    "unknown-inner-option": (["inner=adm"], None, r"Could not find 'inner/adm'"),
    "unknown-preset": (["experiment=nope"], None, r"Could not find 'experiment/nope'"),
    "step-size-overflow": (["-experiment=paper", "inner.beta=3e38"], None,
                           r"inner\.beta \(the inner step size β\) must be at most 1e\+30; got 3e\+38"),
    "env-nan": (["experiment=cheetah_vel", "transitions=null", "env.ctrl_cost_weight=nan"], None,
                r"env\.ctrl_cost_weight must be a finite number; got nan"),
    "env-negative-cost": (["experiment=cheetah_vel", "transitions=null", "env.ctrl_cost_weight=-1"], None,
                          r"env\.ctrl_cost_weight must be >= 0 \(a cost's weight"),
    "one-trajectory-loo": (["env.num_trajectories=1", "estimator.baseline=leave_one_out"], None,
                           r"env\.num_trajectories=1: the estimator\.baseline=leave_one_out baseline needs at least 2"),
    "fewer-iterations": (["iterations=2"], None,
                         r"iterations=2, but \S+last\.pt already holds iteration 3: the run is past it"),
    "checkpoint-is-a-folder": ([], _checkpoint_is_a_folder, r"last\.pt is a folder, not a checkpoint file"),
    "nan-in-checkpoint": ([], _nan_in_checkpoint, r"last\.pt is corrupt: algo/w\[module\.0\.module\.net\.0\.weight\] "
                                                  r"hold\(s\) a NaN or Inf"),
}


def _args(overrides: list[str]) -> list[str]:
    """TINY with ``overrides``: ``-key=value`` drops TINY's entry (the default preset instead of the paper's)."""
    drop = {o[1:] for o in overrides if o.startswith("-")}
    return [*(a for a in TINY if a not in drop), *(o for o in overrides if not o.startswith("-"))]


@pytest.mark.parametrize("case", sorted(CLI_REFUSALS))
def test_a_refused_command_exits_2_naming_the_field_and_leaves_the_run_dir_as_it_was(cli_run, tmp_path, case):
    overrides, damage, match = CLI_REFUSALS[case]
    run = shutil.copytree(cli_run, tmp_path / "run")
    if damage is not None:
        damage(run)
    before = _hashes(run)
    code, text = _train_py([*_args(overrides), f"hydra.run.dir={run}"], tmp_path / "cmd.log")
    assert code == 2, text[-3000:]
    assert re.search(match, text), text[-3000:]
    assert "Traceback" not in text
    assert _hashes(run) == before


def test_a_sweep_with_a_job_that_cannot_run_is_refused_before_any_job_starts(tmp_path):
    sweep = tmp_path / "sweep"
    code, text = _train_py(["-m", *TINY, "algo=memrl,maml", "inner.beta=0.05,-1", "logger=none",
                            f"hydra.sweep.dir={sweep}"], tmp_path / "sweep.log")
    assert code == 2, text[-3000:]
    assert re.search(r"sweep job 1 of 4 \(algo=memrl inner\.beta=-1\) cannot run: inner\.beta .* must be > 0", text), \
        text[-3000:]
    assert not sweep.exists()                               # no job ran, none wrote a run dir


def test_a_sweep_check_passes_a_sweep_that_can_run():
    from memrl_trl import cli

    cli._check_sweep(["-m", *TINY, "algo=memrl,maml,maml_trpo", "inner.beta=0.05,0.1"])   # raises if refused


def test_a_command_refused_while_a_run_trains_leaves_its_dir_as_it_was(tmp_path):
    """The second command (the same one, and one with a bad value) while the first holds the run dir: the first is
    held still (SIGSTOP) so that only the second could change a byte meanwhile."""
    run = tmp_path / "run"
    first = _spawn([*SIGNAL_BASE, "iterations=100000", f"hydra.run.dir={run}"], tmp_path / "first.log")
    _wait_for(_ckpt(run), first)
    _wait_for(run / "train.log", first)
    os.kill(first.pid, signal.SIGSTOP)
    try:
        before = _hashes(run)
        assert ".hydra/overrides.yaml" in before and "train.log" in before
        code, text = _train_py([*SIGNAL_BASE, "iterations=100000", "seed=5", f"hydra.run.dir={run}"],
                               tmp_path / "second.log")
        assert code == 2 and re.search(rf"{re.escape(str(run))} is in use by pid {first.pid}", text), text[-2000:]
        code, text = _train_py([*SIGNAL_BASE, "inner.beta=-1", f"hydra.run.dir={run}"], tmp_path / "third.log")
        assert code == 2 and "inner.beta" in text, text[-2000:]
        assert _hashes(run) == before
    finally:
        os.kill(first.pid, signal.SIGCONT)
    os.kill(first.pid, signal.SIGTERM)
    first.join(30)
    assert first.exitcode == 143
    assert "seed=5" not in (run / ".hydra" / "overrides.yaml").read_text()
    assert "in use by" not in (run / "train.log").read_text()


@pytest.mark.slow
def test_two_runs_started_together_leave_one_runs_record(tmp_path):
    """Whichever takes the lock writes the whole record; the other is refused (or, started after the first ended,
    resumes it with its own seed): the summary, the checkpoint and .hydra/ always name the same seed."""
    import yaml

    run = tmp_path / "run"
    procs = {seed: _spawn([*TINY, "iterations=20", f"seed={seed}", f"hydra.run.dir={run}"], tmp_path / f"{seed}.log")
             for seed in (1, 2)}
    for proc in procs.values():
        proc.join(120)
    codes = {seed: proc.exitcode for seed, proc in procs.items()}
    assert sorted(codes.values()) in ([0, 2], [0, 0]), codes
    seed = int(_strict_json(run / "summary.json")["seed"])
    assert yaml.safe_load((run / ".hydra" / "config.yaml").read_text())["seed"] == seed
    assert f"seed={seed}" in yaml.safe_load((run / ".hydra" / "overrides.yaml").read_text())
    assert load_checkpoint(_ckpt(run))["config"]["seed"] == seed
    refused = [s for s, c in codes.items() if c == 2]
    if refused:
        assert refused != [seed]
        assert "in use by" in (tmp_path / f"{refused[0]}.log").read_text()
        assert "in use by" not in (run / "train.log").read_text()


def _fill_disk_child(argv: list[str], log_path: str, limit: int) -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))      # Python ignores SIGXFSZ: writes fail (EFBIG)
    _child(argv, log_path, None)


def test_a_disk_that_fills_during_a_checkpoint_exits_2_and_keeps_the_old_checkpoint(cli_run, tmp_path):
    run = shutil.copytree(cli_run, tmp_path / "run")
    old = _ckpt(run).read_bytes()
    log_path = tmp_path / "full.log"
    proc = FORK.Process(target=_fill_disk_child, daemon=True,
                        args=(["train.py", *TINY, "iterations=5", f"hydra.run.dir={run}"], str(log_path),
                              len(old) // 2))
    proc.start()
    proc.join(60)
    text = log_path.read_text()
    assert proc.exitcode == 2, text[-3000:]
    ckpt = re.escape(str(_ckpt(run)))
    assert re.search(rf"could not write the checkpoint {ckpt} \((RuntimeError|OSError): .*the disk is full.*{ckpt} "
                     rf"was left as it was", text), text[-3000:]
    assert "Traceback" not in text
    assert _ckpt(run).read_bytes() == old and not _tmp_files(run)


def test_sigint_to_the_evaluate_cli_exits_130_with_one_line(good_run, tmp_path):
    log_path = tmp_path / "eval.log"
    proc = _spawn([str(good_run[0]), "eval.repeats=100000", f"eval.out={tmp_path / 'out'}"], log_path,
                  module="memrl_trl.evaluate")
    time.sleep(1.0)
    os.kill(proc.pid, signal.SIGINT)
    proc.join(30)
    text = log_path.read_text()
    assert proc.exitcode == 130, text[-3000:]
    assert "Traceback" not in text and text.strip().splitlines()[-1] == \
        "interrupted (SIGINT): the evaluation stopped before it finished"
    assert not (tmp_path / "out").exists()


def test_a_signal_while_the_final_outputs_are_written_completes_the_run(tmp_path, monkeypatch, caplog):
    from memrl_trl.run_state import Run

    finish = Run.finish

    def signalled(self):
        os.kill(os.getpid(), signal.SIGINT)           # recorded by the run's handler: the outputs are written in full
        return finish(self)

    monkeypatch.setattr(Run, "finish", signalled)
    summary = trainer.train(compose_cfg(TINY), tmp_path)
    assert summary["iterations"] == 3 and (tmp_path / "summary.json").exists()
    assert re.search(r"signal 2 received while the run wrote its final outputs: all 3 iterations were done, so it "
                     r"finished writing them; the run is complete", caplog.text)
