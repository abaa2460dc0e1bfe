"""The meta-training loop: build the components from a Hydra config, train, evaluate, write the run.

``train(cfg)`` is what ``train.py`` calls and what tests and notebooks import. It knows no task family: the env,
the task sampler, the policy, the algorithm and the evaluator come from the config, and what a family offers
beyond the contract of :mod:`memrl_trl.envs.family` (an exact model, its own figures) is reached through the env.
A run directory receives ``summary.json``, the scalar metrics through TorchRL's loggers (``metrics/...``),
``figures/*.png``, ``eval_history.json``, ``config_history.json`` and ``checkpoints/last.pt``.

What a run guarantees:

* Bad input is refused before anything is built or written (:func:`~memrl_trl.validation.check_run_config`).
* One run per directory: a second one is refused at once, naming the holder (:class:`~memrl_trl.rundir.RunLock`).
* Resume: starting again with the same run directory continues from the checkpoint (saved after the t = 0
  evaluation, every ``checkpoint_interval`` iterations, at the end and on an interrupt) and ends with the same w
  as an uninterrupted run. The metrics then hold every step exactly once, ``wall_time_s`` is the total over the
  segments, and ``config_history.json`` records every segment with the values it changed. A checkpoint that is
  corrupt, foreign or does not fit the config is refused with the file, the mismatch and the fix. A fresh start
  (``resume=false``, or no checkpoint) moves an earlier run's outputs to ``previous/<time>/``.
* Interrupts: SIGINT (Ctrl-C) and SIGTERM only set a flag, read between the pieces of an iteration, so they
  never land inside a computation; the run then saves the last complete iteration and raises
  :class:`RunInterrupted` (``train.py`` exits with 128 + the signal number: 130, 143). A second signal stops at
  once, still saving the last complete iteration.
* Divergence: a NaN or Inf in w, θ^k, θ̃, a gradient or a loss raises
  :class:`~memrl_trl.validation.NonFiniteError`, which names the iteration, the quantity and the step size to
  lower; the checkpoint then holds the last finite iteration (a non-finite w is never saved). With
  ``on_nonfinite=skip`` such an iteration is dropped instead (w stays, the random streams move on), up to
  :data:`MAX_CONSECUTIVE_SKIPS` in a row.
* Random streams: the training trajectories of task slot i at iteration t draw from a stream keyed by (seed, t,
  slot i) alone (:mod:`memrl_trl.streams`), so no generator state carries over between iterations and a task's
  trajectories do not depend on the tasks beside it.
* Several processes (``torchrun --nproc_per_node=N train.py ...``, :mod:`memrl_trl.distributed`): each process
  runs its share of every meta-batch, the meta-directions and metrics are means over the whole meta-batch
  (all-reduced), and for the same seed the run ends with the same w as one process. Rank 0 alone evaluates and
  writes the run directory. A process that dies ends the job: the others stop at their next collective with
  :class:`~memrl_trl.distributed.ProcessGroupLost`, rank 0 first saving the last complete iteration, so the same
  command resumes it (with any number of processes).
"""

from __future__ import annotations

import copy
import inspect
import logging
import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
import torch.distributed as dist
from hydra.errors import InstantiationException
from hydra.utils import get_class, get_method, instantiate
from omegaconf import DictConfig, OmegaConf, open_dict
from tensordict import TensorDict, TensorDictBase
from tqdm.auto import tqdm

from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from memrl_trl.distributed import (
    ProcessGroupLost,
    TaskShard,
    export_submitit_environment,
    init_from_environment,
    process_seed,
)
from memrl_trl.envs.family import env_facts, flat_task_fields, random_generators, task_index
from memrl_trl.evaluators import upgrade_evaluator_target
from memrl_trl.interrupts import RunInterrupted, Signals, SignalStop
from memrl_trl.loggers import build_logger, close_logger, log_hparams
from memrl_trl.objectives.policy_gradient import sampled_return
from memrl_trl.plotting import plot_inner_step_curves, plot_learning_curve
from memrl_trl.rundir import (
    RunLock,
    archive_outputs,
    clean_temp_files,
    config_changes,
    describe_changes,
    truncate_csv_logs,
    write_json,
)
from memrl_trl.streams import PHASES, TaskStreams
from memrl_trl.validation import ConfigError, NonFiniteError, all_finite, check_run_config, describe_nonfinite

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

    from memrl_trl.adaptation.source import ObjectiveSource
    from memrl_trl.envs.tasks import TaskSampler
    from memrl_trl.meta.base import MetaAlgorithm

__all__ = ["train", "build", "build_policy", "RunComponents", "RunInterrupted", "MAX_CONSECUTIVE_SKIPS"]

log = logging.getLogger(__name__)

#: per-task training metrics are logged only for task sets this small (one CSV file per task and metric)
MAX_PER_TASK_LOGS = 16
#: with on_nonfinite=skip, this many non-finite iterations in a row stop the run (the step size is too large)
MAX_CONSECUTIVE_SKIPS = 5
_AFRESH = "To start this run afresh instead, pass resume=false or another hydra.run.dir (resume=false moves the " \
          "old run to previous/<time>/)."


def _output_dir(out_dir) -> Path:
    if out_dir is not None:
        return Path(out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not running under @hydra.main
        return Path(os.getcwd())


def _instantiate(node, **kwargs):
    """``hydra.utils.instantiate``, but a component's own ValueError/TypeError reaches the user unwrapped."""
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as e:
        if isinstance(e.__cause__, (ValueError, TypeError)):
            raise e.__cause__ from None
        raise


class _FiniteSampler(TrajectorySampler):
    """A :class:`~memrl_trl.adaptation.TrajectorySampler` that refuses to roll out parameters holding a NaN or an
    Inf: every algorithm draws its batches at θ^k through ``sample``, so a diverged iterate stops here with the
    quantity named, before the policy's distribution rejects it with an unrelated message."""

    hint = "a step size is too large"
    #: transitions sampled so far (every batch's B·D·H)
    transitions = 0

    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        if params is not None and not all_finite(params):
            raise NonFiniteError(
                f"the policy parameters handed to the sampler (w, an inner iterate θ^k, or θ̃) are not finite "
                f"({describe_nonfinite(params, params.batch_dims)}). Likely cause: {self.hint}.")
        batch = super().sample(params)
        self.transitions += batch.numel()
        action = batch.get("action", None)
        if isinstance(action, torch.Tensor) and not all_finite(action):
            # finite parameters so large that the policy's distribution overflows (e.g. exp of a huge log-std)
            values = (TensorDict.from_module(self.policy) if params is None else params).values(True, True)
            largest = max(float(v.detach().abs().max()) for v in values)
            raise NonFiniteError(
                f"the policy sampled non-finite actions at finite parameters (the largest |parameter| is "
                f"{largest:.3g}): its distribution overflowed, the parameters diverged. Likely cause: {self.hint}.")
        return batch


def _inner_hint(cfg: DictConfig) -> str:
    beta = cfg.inner.get("beta") if cfg.get("inner") is not None else None
    return (f"the inner step size inner.beta={beta} is too large for these rewards; lower it (or set "
            f"estimator.normalize_advantages=true, which makes steps free of reward units)")


def _step_hint(cfg: DictConfig) -> str:
    """Either step size: what the sampler says, which cannot tell w from an inner iterate."""
    beta = cfg.inner.get("beta") if cfg.get("inner") is not None else None
    return (f"a step size too large for these rewards: the meta step algo.alpha={cfg.algo.get('alpha')} or the "
            f"inner step inner.beta={beta}; lower it (or set estimator.normalize_advantages=true, which makes steps "
            f"free of reward units)")


def _meta_hint(cfg: DictConfig) -> str:
    alpha = cfg.algo.get("alpha")
    opt = " (the meta-optimizer's learning rate)" if cfg.algo.get("meta_optimizer") else ""
    return f"the meta step size algo.alpha={alpha}{opt} is too large, or θ̃ diverged; lower algo.alpha"


def build_policy(cfg: DictConfig, env, seed: int):
    """The policy of ``cfg.policy`` for ``env``: its ``???`` keys filled from the env's specs (``obs_dim``,
    ``obs_scale``, ``num_actions`` or ``action_dim``/``action_low``/``action_high``, see
    :func:`~memrl_trl.envs.family.env_facts`), its initial weights drawn from ``seed`` without disturbing the
    global generator, on the env's device."""
    node = cfg.policy
    facts = env_facts(env)
    fill = {}
    for key in node:
        if not OmegaConf.is_missing(node, key):
            continue
        if key not in facts:
            offered = sorted(k for k in facts if not k.endswith("_spec"))
            hint = (" The env's actions are continuous: choose a policy for them, e.g. policy=gaussian_mlp."
                    if key == "num_actions" and "action_dim" in facts else
                    " The env's actions are discrete: choose a policy for them, e.g. policy=mlp."
                    if key == "action_dim" and "num_actions" in facts else "")
            raise ValueError(f"policy.{key} is ??? (filled from the env's specs), but {type(env).__name__}'s specs "
                             f"give only {offered}; set policy.{key} yourself.{hint}")
        fill[key] = facts[key]
    try:
        accepted = inspect.signature(get_method(node._target_)).parameters
    except (AttributeError, ValueError, TypeError):
        accepted = {}
    device = str(env.device)
    for key, value in (("seed", int(seed)), ("device", device)):
        if key in accepted and key not in node:
            fill[key] = value
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        policy = _instantiate(node, **fill)
    return policy.to(device)


@dataclass(frozen=True)
class RunComponents:
    """Every component of a run, as :func:`build` makes them from a config.

    Attributes:
        tasks: the task sampler (``cfg.tasks``): training meta-batches and the evaluation tasks.
        eval_tasks: the evaluation tasks ``[N]`` (``tasks.eval_tasks()``), already set in ``eval_env``.
        train_env: the training env, ``[B, D]`` (B = ``algo.meta_batch_size``).
        eval_env: the evaluation env, ``[N, D]``.
        policy: the policy; its parameters are the meta-parameters w.
        algo: the meta-algorithm (``cfg.algo``) with its inner solver (``cfg.inner``).
        evaluator: the evaluator (``cfg.evaluator``) of ``eval_env``.
        train_sampler: the objective source of the training tasks: a trajectory sampler, or with
            ``exact=true`` an exact oracle wrapping one (:mod:`memrl_trl.adaptation.source`).
        eval_sampler: the same for the evaluation tasks.
        task_rng: the generator of the training meta-batches (seeded from ``cfg.seed``).
        shard: this process's share of every meta-batch (:class:`~memrl_trl.distributed.TaskShard`; all of it
            with one process): ``train_env`` and ``train_sampler`` run its tasks only.
        train_streams: the per-task random streams of ``train_sampler`` (:mod:`memrl_trl.streams`), one slot per
            task of ``shard``; the trainer keys them by (iteration, phase) before each phase's batches.
        train_trajectories: the trajectory sampler of the training tasks (``train_sampler`` itself, or the one
            inside the exact oracle); its ``transitions`` counts every transition it sampled.

    The fields cannot be reassigned; the components themselves are live objects. :meth:`close` closes both
    samplers (a Collector's workers), which every user of :func:`build` must do when done.
    """

    tasks: TaskSampler
    eval_tasks: TensorDictBase
    train_env: EnvBase
    eval_env: EnvBase
    policy: torch.nn.Module
    algo: MetaAlgorithm
    evaluator: Callable[..., dict]
    train_sampler: ObjectiveSource
    eval_sampler: ObjectiveSource
    task_rng: torch.Generator
    shard: TaskShard
    train_streams: TaskStreams
    train_trajectories: TrajectorySampler

    def close(self) -> None:
        """Close the training and the evaluation sampler (or oracle)."""
        self.train_sampler.close()
        self.eval_sampler.close()


def build(cfg: DictConfig) -> RunComponents:
    """Instantiate every component of a run from ``cfg`` (raises on bad input before anything runs).

    Returns a :class:`RunComponents` (``tasks``, ``eval_tasks``, ``train_env``, ``eval_env``, ``policy``,
    ``algo``, ``evaluator``, ``train_sampler``, ``eval_sampler``, ``task_rng``, ``shard`` and ``train_streams``);
    call its ``close()`` when done. In a process group (torchrun), the training env holds this process's share of
    the meta-batch.
    """
    check_run_config(cfg)
    if cfg.get("num_threads"):
        torch.set_num_threads(int(cfg.num_threads))
    torch.manual_seed(cfg.seed)
    tasks = _instantiate(cfg.tasks)
    make_env = _instantiate(cfg.env)
    B = cfg.algo.meta_batch_size
    if int(B) != B or B < 1:
        raise ValueError(f"algo.meta_batch_size (B) must be an integer >= 1; got {B!r}.")
    limit = tasks.max_meta_batch_size
    if limit is not None and B > limit:
        raise ValueError(f"algo.meta_batch_size={B} exceeds the {limit} training tasks of the task sampler "
                         f"(tasks are drawn without replacement); set algo.meta_batch_size to a value in [1, {limit}].")
    shard = TaskShard.of_process_group(int(B))
    train_env = make_env(num_tasks=shard.size, seed=cfg.seed)
    tasks.check(train_env)
    eval_tasks = tasks.eval_tasks()
    eval_env = make_env(num_tasks=len(eval_tasks), seed=cfg.seed + 1)
    eval_env.set_task(eval_tasks)
    policy = build_policy(cfg, train_env, cfg.seed)
    algo = _instantiate(cfg.algo)(policy=policy, inner=_instantiate(cfg.inner), estimator=_instantiate(cfg.estimator))
    algo.shard = shard
    backend = cfg.get("sampler_backend", "collector")
    streams = TaskStreams(cfg.seed, shard.slots)
    train_sampler = trajectories = _FiniteSampler(train_env, policy, backend=backend, streams=streams)
    eval_sampler = _FiniteSampler(eval_env, policy, backend=backend)
    train_sampler.hint = eval_sampler.hint = _step_hint(cfg)
    if cfg.get("exact", False):
        # exact=true: algorithms draw exact J_i (and its gradients) from the family's exact model instead of
        # samples; the samplers stay inside the oracles for the sampled diagnostics.
        for env in (train_env, eval_env):
            if not callable(getattr(env, "exact_model", None)):
                raise ValueError(f"exact=true needs a tabular task family (an env with exact_model(gamma)); "
                                 f"{type(env).__name__} has none. Run with exact=false.")
        train_sampler = train_env.exact_model(cfg.gamma).oracle(policy, train_sampler)
        eval_sampler = eval_env.exact_model(cfg.gamma).oracle(policy, eval_sampler)
    evaluator = _instantiate(cfg.evaluator)(env=eval_env, policy=policy, gamma=cfg.gamma, seed=cfg.seed)
    return RunComponents(
        tasks=tasks,
        eval_tasks=eval_tasks,
        train_env=train_env,
        eval_env=eval_env,
        policy=policy,
        algo=algo,
        evaluator=evaluator,
        train_sampler=train_sampler,
        eval_sampler=eval_sampler,
        task_rng=torch.Generator().manual_seed(cfg.seed),
        shard=shard,
        train_streams=streams,
        train_trajectories=trajectories,
    )


def _key(key) -> str:
    return ".".join(key) if isinstance(key, tuple) else str(key)


def _check_layout(state, path: Path) -> None:
    """Refuse a loadable file that is not a run's checkpoint (a foreign state, a hand-made file)."""
    problems = []
    if not isinstance(state, dict):
        problems.append(f"its top level is a {type(state).__name__}, not a dict")
        state = {}
    if not isinstance(state.get("iteration"), int) or state["iteration"] < 0:
        problems.append("no integer 'iteration'")
    algo = state.get("algo")
    if not isinstance(algo, dict) or not isinstance(algo.get("w"), TensorDictBase):
        problems.append("no 'algo' entry with the parameters 'w'")
    rng = state.get("rng")
    if not isinstance(rng, dict) or not isinstance(rng.get("torch"), torch.Tensor):
        problems.append("no 'rng' states")
    if not isinstance(state.get("history"), list) or not state.get("history"):
        problems.append("no evaluation 'history'")
    if not isinstance(state.get("config"), dict):
        problems.append("no 'config'")
    if problems:
        raise CheckpointError(f"{path} is not a memrl-trl run checkpoint ({'; '.join(problems)}): a file written "
                              f"by another tool, or by hand. {_AFRESH}")


class _Run:
    """State of one run, with what a checkpoint needs to continue it exactly."""

    def __init__(self, cfg: DictConfig, out: Path):
        self.cfg, self.out = cfg, out
        self.parts = build(cfg)
        self.algo = self.parts.algo
        self.shard = self.parts.shard
        self.writer = self.shard.is_writer          # rank 0 alone evaluates and writes the run directory
        self.iteration = 0
        self.history: list[dict] = []
        self.ckpt_path = out / "checkpoints" / "last.pt"
        self.config_history: list[dict] = []
        self.skipped: list[int] = []
        self.transitions = 0                           # sampled by the algorithm's steps, all processes together
        self.saved_iteration: int | None = None       # the iteration that checkpoints/last.pt holds
        self.wall_before = 0.0                         # wall time of the earlier segments
        self.segment_start: float | None = None        # when this segment's iterations began

    def wall_time(self) -> float:
        """The meta-iterations' wall time over all segments (the build and the t = 0 evaluation not counted)."""
        running = 0.0 if self.segment_start is None else time.perf_counter() - self.segment_start
        return self.wall_before + running

    def state(self) -> dict:
        p = self.parts
        return {
            "iteration": self.iteration,
            "algo": self.algo.state_dict(),
            "rng": {
                "torch": torch.get_rng_state(),
                # on a GPU the policy samples from the CUDA generator: keep it too, for an exact resume
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None,
                "tasks": p.task_rng.get_state(),
                "train_env": [g.get_state() for g in random_generators(p.train_env)],
                "eval_env": [g.get_state() for g in random_generators(p.eval_env)],
            },
            "history": list(self.history),
            "config": OmegaConf.to_container(self.cfg, resolve=True),
            "config_history": list(self.config_history),
            "skipped_iterations": list(self.skipped),
            "wall_time_s": self.wall_time(),
            "train_transitions": self.transitions,
        }

    def _check_fits(self, state: dict, changes: dict) -> None:
        """Refuse a checkpoint whose w does not fit this config's policy, naming the entry and the shapes."""
        theirs = {_key(k): tuple(v.shape) for k, v in state["algo"]["w"].items(True, True)}
        mine = {_key(k): tuple(v.shape) for k, v in self.algo.w.data.items(True, True)}
        if theirs == mine:
            return
        key = next(k for k in sorted(set(theirs) | set(mine)) if theirs.get(k) != mine.get(k))
        shape = {k: list(d[key]) if key in d else "absent" for k, d in (("saved", theirs), ("now", mine))}
        changed = describe_changes({k: v for k, v in changes.items() if k != "iterations"})
        raise CheckpointError(
            f"{self.ckpt_path} does not fit this run's policy: w[{key}] has shape {shape['saved']} in the checkpoint "
            f"but {shape['now']} in this config (config values changed since it was written: {changed}). Resume "
            f"with the checkpoint's values of those keys. {_AFRESH}")

    def load(self, state: dict) -> dict:
        """Continue from ``state``; returns the config changes since it was written (``config_changes``)."""
        p = self.parts
        now = OmegaConf.to_container(self.cfg, resolve=True)
        # a checkpoint from before the evaluators' module was renamed names the old path: not a change
        changes = config_changes(upgrade_evaluator_target(dict(state["config"])), now)
        self._check_fits(state, changes)
        try:
            self.algo.load_state_dict(state["algo"])
            torch.set_rng_state(state["rng"]["torch"])
            if state["rng"].get("cuda") is not None and torch.cuda.is_available():
                torch.cuda.set_rng_state_all(state["rng"]["cuda"])
            p.task_rng.set_state(state["rng"]["tasks"])
            for name in ("train_env", "eval_env"):
                saved = state["rng"][name]
                saved = [saved] if isinstance(saved, torch.Tensor) else saved     # checkpoints of one env generator
                for g, s in zip(random_generators(getattr(p, name)), saved):
                    g.set_state(s)
        except (RuntimeError, ValueError, KeyError, TypeError, IndexError) as err:
            raise CheckpointError(
                f"{self.ckpt_path} could not be restored into this run ({type(err).__name__}: {err}); config values "
                f"changed since it was written: {describe_changes(changes)}. {_AFRESH}") from None
        self.iteration = state["iteration"]
        self.history = list(state["history"])
        self.config_history = list(state.get("config_history") or
                                    [{"segment": 0, "iteration": 0, "config": dict(state["config"])}])
        self.skipped = list(state.get("skipped_iterations", []))
        self.wall_before = float(state.get("wall_time_s", 0.0))
        self.transitions = int(state.get("train_transitions", 0))
        self.saved_iteration = self.iteration
        if self.writer and any(k != "iterations" for k in changes):
            log.warning("resuming %s at iteration %d with a changed config (%s); the run continues with the new "
                        "values, recorded in config_history.json", self.ckpt_path, self.iteration,
                        describe_changes({k: v for k, v in changes.items() if k != "iterations"}))
        return changes

    def begin_segment(self, changes: dict | None) -> None:
        """Record this segment (a fresh start with its config, or a resume with what it changed)."""
        if not self.writer:
            return
        record = {"segment": len(self.config_history), "iteration": self.iteration,
                  "started": time.strftime("%Y-%m-%d %H:%M:%S"), "host": socket.gethostname(), "pid": os.getpid(),
                  "processes": self.shard.world_size}
        try:
            from hydra.core.hydra_config import HydraConfig

            record["overrides"] = list(HydraConfig.get().overrides.task)
        except ValueError:          # not running under @hydra.main
            pass
        if changes is None:
            record["config"] = OmegaConf.to_container(self.cfg, resolve=True)
        else:
            record["changed"] = changes
        self.config_history.append(record)
        write_json(self.out / "config_history.json", self.config_history, indent=2)

    def save(self, state: dict | None = None) -> None:
        if not self.writer:
            return
        state = self.state() if state is None else state
        if not all_finite(state["algo"]["w"]):       # never replace the last good checkpoint with a diverged w
            raise NonFiniteError(f"w is not finite ({describe_nonfinite(state['algo']['w'])}); "
                                 f"{self.ckpt_path} was left as it was.")
        save_checkpoint(state, self.ckpt_path)
        self.saved_iteration = state["iteration"]

    def evaluate(self) -> dict:
        p = self.parts
        ev = p.evaluator
        entry = ev(self.algo, p.eval_sampler, p.eval_tasks, iteration=self.iteration)
        values = [entry["mean"].get(ev.headline)] + list(entry.get(ev.headline, []))
        bad = [v for v in values if isinstance(v, float) and not math.isfinite(v)]
        if bad:
            raise NonFiniteError(f"the evaluation's {ev.headline} is not finite ({bad[0]}) although w is. Likely "
                                 f"cause: {_inner_hint(self.cfg)}.")
        self.history.append(entry)
        return entry

    def check_step(self, step, post: torch.Tensor) -> None:
        """Raise NonFiniteError when the step left a NaN or Inf in θ̃, the meta-gradient, w or a metric."""
        cfg = self.cfg
        quantities = [("θ̃ (the adapted parameters)", step.adaptation.theta, _inner_hint(cfg)),
                      ("the meta-gradient", step.meta_gradient, _meta_hint(cfg)),
                      ("w (the meta-parameters)", self.algo.w.data, _meta_hint(cfg))]
        for name, value, hint in quantities:
            if value is not None and not all_finite(value):
                raise NonFiniteError(f"{name} is not finite ({describe_nonfinite(value, value.batch_dims)}). "
                                     f"Likely cause: {hint}.")
        for key, value in step.metrics.items():
            if isinstance(value, float) and not math.isfinite(value):
                raise NonFiniteError(f"the metric {key} (a loss or a norm) is {value}. Likely cause: "
                                     f"{_inner_hint(cfg)}.")
        if not bool(torch.isfinite(post).all()):
            raise NonFiniteError(f"the adapted policies' sampled returns are not finite. Likely cause: "
                                 f"{_inner_hint(cfg)}.")

def _log_eval(logger, evaluator, entry: dict) -> None:
    """``eval/<metric>`` for every mean over tasks, and ``eval/task_<i>/<metric>`` for small task sets."""
    if logger is None:
        return
    t = entry["iteration"]
    for key, value in entry["mean"].items():
        if isinstance(value, (int, float)):
            logger.log_scalar(f"eval/{key}", value, step=t)
    n = len(entry[evaluator.per_task_logs[0]])
    if n <= MAX_PER_TASK_LOGS:
        for key in evaluator.per_task_logs:
            for i, value in enumerate(entry[key]):
                logger.log_scalar(f"eval/task_{i}/{key}", value, step=t)


def _summary(run: _Run, wall_time: float) -> dict:
    """The run's summary: per evaluation task its parameters and returns, and the means over tasks."""
    ev = run.parts.evaluator
    last, first = run.history[-1], run.history[0]
    fields = list(flat_task_fields(run.parts.eval_tasks))      # the entry's task fields, named as it names them
    keys = [k for k in ev.per_task_keys + tuple(k + "_ci95" for k in ev.per_task_keys) if k in last]
    n = len(last[ev.headline])
    tasks = [{key: last[key][i] for key in fields + keys} for i in range(n)]

    def means(entry: dict) -> dict:
        return {(k[:-5] + "_mean_ci95" if k.endswith("_ci95") else k + "_mean"): v for k, v in entry["mean"].items()}

    summary = {
        "algo": run.algo.name,
        "iterations": run.iteration,
        "wall_time_s": round(wall_time, 3),
        "train_transitions": run.transitions,
        "train_transitions_per_s": round(run.transitions / wall_time, 1) if wall_time > 0 else None,
        "seed": int(run.cfg.seed),
        "evaluator": ev.name,
        "repeats": last["repeats"],
        "headline_metric": f"{ev.headline}_mean",
        "tasks": tasks,
        **means(last),
        f"{ev.headline}_min": min(last[ev.headline]),
        "initial": {k: v for k, v in means(first).items() if not k.endswith("_ci95")},
    }
    if run.skipped:
        summary["skipped_iterations"] = list(run.skipped)      # on_nonfinite=skip dropped these
    return summary


def apply_transition_budget(cfg: DictConfig) -> DictConfig:
    """``cfg`` itself when ``cfg.transitions`` is null; else a copy whose ``iterations`` the budget sets (and whose
    ``transitions`` is null, so that it is a plain run of that many iterations: the one checkpointed and resumed).

    iterations = transitions // (n · B · D · H), with n the batches of D trajectories of B tasks that one
    meta-iteration of the configured algorithm samples (``batches_per_iteration(K)`` of its class: MEMRL K,
    FO-MAML, MAML and MAML-TRPO K + 1, ...), so that every algorithm gets the same number of sampled training
    transitions (the evaluations and the trainer's diagnostic batch are not counted).
    :func:`~memrl_trl.validation.check_run_config` has made sure that exactly one of the two is set.
    """
    budget = cfg.get("transitions")
    if budget is None:
        return cfg
    algo_cls = get_class(cfg.algo._target_)
    per_iteration = (algo_cls.batches_per_iteration(int(cfg.inner.steps)) * int(cfg.algo.meta_batch_size)
                     * int(cfg.env.num_trajectories) * int(cfg.env.horizon))
    if budget < per_iteration:
        raise ConfigError(f"transitions={budget} is less than one meta-iteration of {algo_cls.__name__} "
                          f"({per_iteration} transitions); raise it or set iterations instead (transitions=null).")
    cfg = copy.deepcopy(cfg)
    with open_dict(cfg):
        cfg.iterations, cfg.transitions = int(budget) // per_iteration, None
    log.info("transitions=%d: %d iterations of %s at %d sampled transitions each", budget, cfg.iterations,
             algo_cls.__name__, per_iteration)
    return cfg


def train(cfg: DictConfig, out_dir: str | os.PathLike | None = None) -> dict:
    """Run (or resume) one meta-training experiment and return its summary.

    Args:
        cfg: the composed config (``conf/config.yaml``).
        out_dir: the run directory; defaults to Hydra's output dir, or the working directory outside Hydra.

    Returns:
        the summary dict also written to ``summary.json``.

    Raises:
        ConfigError: (a ``ValueError``) a config value out of range, before anything is written.
        RunDirBusy: another run holds the run directory.
        CheckpointError: the checkpoint to resume from is corrupt, foreign or does not fit the config.
        NonFiniteError: the run diverged (see the module docstring); the checkpoint holds the last finite state.
        RunInterrupted: SIGINT or SIGTERM (a ``KeyboardInterrupt``); the last complete iteration was saved.
        ProcessGroupLost: (several processes) another process of the job died; rank 0 saved the last complete
            iteration.

    Launched by torchrun (``WORLD_SIZE`` > 1), every process calls ``train``: it joins the process group, runs its
    share of the meta-batches, and returns the summary that rank 0 wrote; only rank 0 touches ``out_dir``. So does
    every task of a submitit job (``hydra/launcher=slurm`` with several tasks), whose SLURM variables are turned
    into torchrun's first.
    """
    export_submitit_environment()
    check_run_config(cfg)
    cfg = apply_transition_budget(cfg)
    owns_group = init_from_environment(str(cfg.get("device", "cpu")))
    try:
        out = _output_dir(out_dir)
        if dist.is_initialized() and dist.get_rank() > 0:       # the other processes write nothing
            with Signals() as signals:
                return _train(cfg, out, signals)
        out.mkdir(parents=True, exist_ok=True)
        with RunLock(out), Signals() as signals:
            return _train(cfg, out, signals)
    finally:
        if owns_group:
            dist.destroy_process_group()


def _read_checkpoint(cfg: DictConfig, path: Path, shard: TaskShard) -> dict | None:
    """The checkpoint to resume from (``None``: start afresh), read and checked by rank 0 and handed to every
    process, so that the other processes need not see rank 0's files (multi-node jobs); a refusal reaches all."""
    found = None
    if shard.is_writer and cfg.resume and path.exists():
        try:
            try:
                state = load_checkpoint(path)
            except CheckpointError as err:
                raise CheckpointError(f"{err} {_AFRESH}") from None
            _check_layout(state, path)
            found = ("state", state)
        except CheckpointError as err:
            found = ("refused", str(err))
    found = shard.broadcast(found)
    if found is None:
        return None
    if found[0] == "refused":
        raise CheckpointError(found[1])
    return found[1]


def _train(cfg: DictConfig, out: Path, signals: Signals) -> dict:
    shard = TaskShard.of_process_group(int(cfg.algo.meta_batch_size))
    writer = shard.is_writer
    if writer:
        clean_temp_files(out)
    state = _read_checkpoint(cfg, out / "checkpoints" / "last.pt", shard)
    run = _Run(cfg, out)
    p, algo = run.parts, run.algo
    evaluator = p.evaluator
    snapshot, bar, phase, logger = None, None, "evaluation", None
    try:
        signals.check()
        if state is not None:
            changes = run.load(state)
            if writer:
                truncate_csv_logs(out / "metrics", run.iteration)
                log.info("resumed from %s at iteration %d", run.ckpt_path, run.iteration)
        else:
            changes = None
            if writer:
                archive_outputs(out)
        run.begin_segment(changes)
        logger = build_logger(cfg, out) if writer else None
        pool = p.tasks.train_tasks          # a finite pool of training tasks (per-task logs), or None
        per_task = pool is not None and len(pool) <= MAX_PER_TASK_LOGS
        if state is None and writer:
            log_hparams(logger, cfg)
            _log_eval(logger, evaluator, run.evaluate())
            run.save()
        if shard.distributed and writer:
            log.info("%d processes: each runs %s of the %d tasks of a meta-batch", shard.world_size,
                     "about " + str(shard.size) if shard.total % shard.world_size else shard.size, shard.total)

        run.segment_start = time.perf_counter()
        bar = tqdm(total=cfg.iterations, initial=run.iteration, desc=f"{algo.name}",
                   disable=not cfg.progress or not writer, dynamic_ncols=True)
        skips = 0
        while run.iteration < cfg.iterations:
            snapshot = run.state() if writer else None     # only rank 0 saves, or rolls back a skip
            signals.check()
            t, phase = run.iteration + 1, "step"
            t0 = time.perf_counter()
            try:
                if shard.rank:      # for distributions that ignore the task streams: a generator of its own
                    torch.manual_seed(process_seed(cfg.seed, shard.rank, t))
                tasks = p.tasks.sample(algo.meta_batch_size, generator=p.task_rng)   # the same on every process
                p.train_sampler.set_tasks(shard.take(tasks))
                p.train_streams.begin(t, PHASES["step"])
                before = p.train_trajectories.transitions
                step = algo.step(p.train_sampler)
                # every process draws the same number of batches of its share: scaled to the whole meta-batch
                sampled = (p.train_trajectories.transitions - before) // shard.size * shard.total
                signals.check()
                p.train_streams.begin(t, PHASES["post"])
                batch = step.post_batch
                if batch is None:           # a diagnostic batch at θ̃, not counted in the training transitions
                    batch = p.train_sampler.sample(step.adaptation.theta)
                post = sampled_return(batch, cfg.gamma)
                run.check_step(step, post)
                signals.check()
            except NonFiniteError as err:
                skips += 1
                if cfg.get("on_nonfinite", "stop") != "skip":
                    raise
                if skips >= MAX_CONSECUTIVE_SKIPS:
                    raise NonFiniteError(f"{err} This is the {skips}th non-finite iteration in a row; "
                                         f"on_nonfinite=skip gives up after {MAX_CONSECUTIVE_SKIPS}.") from None
                algo.load_state_dict(snapshot["algo"])       # w and the meta-optimizer as before the iteration
                run.iteration = t
                run.skipped.append(t)
                log.warning("iteration %d skipped (on_nonfinite=skip; %d in a row): %s", t, skips, err)
                if logger is not None:
                    logger.log_scalar("train/skipped_nonfinite", 1.0, step=t)
            else:
                skips = 0
                run.iteration = t
                run.transitions += sampled
                pre = step.adaptation.history["return"][0]
                metrics = dict(step.metrics)          # means over the whole meta-batch, as the two below
                metrics.update(shard.scalar_means({
                    "train/adapted_return": post,
                    "train/adapted_undiscounted_return": sampled_return(batch, cfg.gamma, discounted=False)}))
                if per_task:
                    pre, post = shard.gather(torch.stack([pre, post], 1)).unbind(1)
                metrics["time/iter_ms"] = 1000 * (time.perf_counter() - t0)
                if logger is not None:
                    logger.log_metrics(metrics, step=t)
                    if per_task:
                        for i, (r0, r1) in enumerate(zip(pre.tolist(), post.tolist())):
                            j = task_index(tasks[i], pool)
                            logger.log_scalar(f"train/task_{j}/pre_adaptation_return", r0, step=t)
                            logger.log_scalar(f"train/task_{j}/adapted_return", r1, step=t)
            phase = "evaluation"
            if writer and (t % cfg.eval_interval == 0 or t == cfg.iterations):
                signals.check()             # an evaluation can be long: a signal that came meanwhile stops first
                entry = run.evaluate()
                _log_eval(logger, evaluator, entry)
                bar.set_postfix({evaluator.headline: f"{entry['mean'][evaluator.headline]:.3f}"})
            if t % cfg.checkpoint_interval == 0 or t == cfg.iterations:
                run.save()
            bar.update(1)
    except BaseException as err:
        if isinstance(err, (SignalStop, KeyboardInterrupt)) or signals.received:
            saved = _save_last_complete(run, snapshot, signals)
            if not signals.received:
                # a KeyboardInterrupt that no handler of ours saw (train() off the main thread, or raised by code)
                log.warning("interrupted; saved iteration %s to %s (run again with the same run dir to resume)",
                            saved, run.ckpt_path)
                raise
            interrupted = RunInterrupted(signals.signum, saved, run.ckpt_path)
            if writer:
                log.warning("%s", interrupted)
            else:
                log.warning("signal %d received: this process stops; rank 0 saves the run", signals.signum)
            raise interrupted from (None if isinstance(err, SignalStop) else err)
        if isinstance(err, NonFiniteError):
            t = run.iteration + 1 if phase == "step" else run.iteration
            where = f"iteration {t}" if phase == "step" else f"the evaluation at iteration {t}"
            saved = _save_last_complete(run, snapshot, signals)
            if not writer:
                kept = "rank 0 keeps the last finite iteration in its checkpoint; fix the step size and run again"
            elif saved is None:
                kept = "nothing was saved (no iteration was complete); fix the step size and run again"
            else:
                kept = (f"{run.ckpt_path} holds iteration {saved}, the last finite state: fix the step size and "
                        f"run again with the same run dir to resume from it (the change is recorded in "
                        f"config_history.json)")
            skip = "" if cfg.get("on_nonfinite", "stop") == "skip" or phase != "step" else \
                ", or pass on_nonfinite=skip to drop such iterations"
            raise NonFiniteError(f"{where}: {err} The run stopped; {kept}{skip}.") from None
        if isinstance(err, ProcessGroupLost):
            saved = _save_last_complete(run, snapshot, signals)
            kept = "" if not writer else \
                " Nothing was saved." if saved is None else \
                (f" {run.ckpt_path} holds iteration {saved}: run the same command again to resume from it (with "
                 f"any number of processes).")
            raise ProcessGroupLost(f"{err}{kept}") from None
        raise
    finally:
        if bar is not None:
            bar.close()
        close_logger(logger)
        p.close()

    if not writer:
        return shard.broadcast(None)          # the summary rank 0 writes below
    state = run.state()
    wall_time = state["wall_time_s"]
    run.save(state)
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    plot_inner_step_curves(run.history[0], run.history[-1], figures / "adaptation.png")
    plot_learning_curve(run.history, evaluator.headline, figures / "learning_curve.png")
    family_figures = getattr(p.eval_env, "plot_run", None)
    if callable(family_figures):
        family_figures(run.history, figures)
    summary = _summary(run, wall_time)
    write_json(out / "summary.json", summary, indent=2)
    write_json(out / "eval_history.json", run.history)
    log.info("%s %.3f (before adaptation %.3f) after %d iterations in %.1fs; run dir %s: figures in %s, summary in %s",
             evaluator.headline, summary[summary["headline_metric"]],
             summary[evaluator.headline.replace("adapted", "meta") + "_mean"], run.iteration, wall_time, out,
             figures, out / "summary.json")
    return shard.broadcast(summary)


def _save_last_complete(run: _Run, snapshot: dict | None, signals: Signals) -> int | None:
    """Save ``snapshot`` (the state before the iteration that was cut short) unless the checkpoint is as new;
    returns the iteration the checkpoint holds. Signals are only recorded meanwhile."""
    signals.saving = True
    try:
        if snapshot is not None and (run.saved_iteration is None or snapshot["iteration"] > run.saved_iteration):
            run.save(snapshot)
    finally:
        signals.saving = False
    return run.saved_iteration
