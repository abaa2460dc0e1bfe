"""The meta-training loop: build the components from a Hydra config, train, evaluate, write the run.

``train(cfg)`` is what ``train.py`` calls and what tests and notebooks import. It knows no task family: the env,
the task sampler, the policy, the algorithm and the evaluator come from the config, and what a family offers
beyond the contract of :mod:`memrl_trl.envs.family` (an exact model, its own figures) is reached through the env.
A run directory receives ``summary.json``, the scalar metrics through TorchRL's loggers (``metrics/...``),
``figures/*.png``, ``eval_history.json``, ``config_history.json`` and ``checkpoints/last.pt``. The components come
from :mod:`memrl_trl.build`, the run's state, checkpoint and outputs from :mod:`memrl_trl.run_state`; this module
is the loop.

What a run guarantees:

* Bad input is refused before anything is built or written (:func:`~memrl_trl.validation.check_run_config`).
* One run per directory: a second one is refused at once, naming the holder (:class:`~memrl_trl.rundir.RunLock`).
* Resume: starting again with the same run directory continues from the checkpoint (saved after the t = 0
  evaluation, every ``checkpoint_interval`` iterations, at the end and on an interrupt) and ends with the same w
  as an uninterrupted run. The metrics then hold every step exactly once, ``wall_time_s`` is the total over the
  segments, and ``config_history.json`` records every segment with the values it changed. A checkpoint that is
  corrupt, foreign or does not fit the config is refused with the file, the mismatch and the fix, and so is one
  whose saved config names a ``_target_`` nobody trusted (:mod:`memrl_trl.trust`; ``trust_targets=[mymodule]``
  trusts a module of yours, and a target this command's own config names is trusted). A fresh start
  (``resume=false``, or no checkpoint) moves an earlier run's outputs to ``previous/<time>/``.
* Interrupts: SIGINT (Ctrl-C) and SIGTERM only set a flag, read between the pieces of an iteration, so they
  never land inside a computation; the run then saves the last complete iteration and raises
  :class:`~memrl_trl.interrupts.RunInterrupted` (``train.py`` exits with 128 + the signal number: 130, 143). A
  second signal stops at once, still saving the last complete iteration.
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
  writes the run directory. A process that dies, or hangs for ``dist_timeout`` seconds, ends the job: the others
  stop with :class:`~memrl_trl.distributed.ProcessGroupLost` (exit code 4), rank 0 first saving the last complete
  iteration, so the same command resumes it (with any number of processes); so does the death of the torchrun
  agent. Rank 0's evaluations do not count against ``dist_timeout`` (:class:`~memrl_trl.peer_watch.PeerWatch`).
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from memrl_trl.build import apply_transition_budget, assemble, build
from memrl_trl.distributed import (
    DEFAULT_TIMEOUT_S,
    ProcessGroupLost,
    TaskShard,
    export_submitit_environment,
    init_from_environment,
    leave_process_group,
    process_seed,
    record_stop,
)
from memrl_trl.envs.family import task_index
from memrl_trl.interrupts import Signals
from memrl_trl.loggers import build_logger, close_logger, log_hparams
from memrl_trl.objectives.policy_gradient import sampled_return
from memrl_trl.resume import read_checkpoint
from memrl_trl.run_state import CHECKPOINT, MAX_PER_TASK_LOGS, Run, log_evaluation
from memrl_trl.rundir import RunLock, archive_outputs, clean_temp_files, truncate_csv_logs
from memrl_trl.streams import PHASES
from memrl_trl.trust import config_targets, trust_names
from memrl_trl.validation import ConfigError, NonFiniteError, check_run_config, check_step

#: ``build`` is re-exported: ``from memrl_trl.trainer import train, build`` is the documented entry point
__all__ = ["train", "build", "MAX_CONSECUTIVE_SKIPS"]

log = logging.getLogger(__name__)

#: with on_nonfinite=skip, this many non-finite iterations in a row stop the run (the step size is too large)
MAX_CONSECUTIVE_SKIPS = 5


def train(cfg: DictConfig, out_dir: str | os.PathLike | None = None, *,
          on_start: Callable[[Path], None] | None = None) -> dict:
    """Run (or resume) one meta-training experiment and return its summary.

    Args:
        cfg: the composed config (``conf/config.yaml``).
        out_dir: the run directory; defaults to Hydra's output dir, or the working directory outside Hydra.
        on_start: called by rank 0 with the run directory once the run holds its lock, has accepted the
            checkpoint (or archived an earlier run) and is about to write: the CLI writes the command's record
            there (``.hydra/``, ``train.log``), so that a refused or concurrent command changes nothing.

    Returns:
        the summary dict also written to ``summary.json``.

    Raises:
        ConfigError: (a ``ValueError``) a config value out of range, before anything is written.
        RunDirBusy: another run holds the run directory.
        CheckpointError: the checkpoint to resume from is corrupt, foreign or does not fit the config.
        UntrustedTarget: (a ``ValueError``) the checkpoint's saved config names a target that is neither trusted
            (``cfg.trust_targets``, :mod:`memrl_trl.trust`) nor named by ``cfg`` itself; nothing was built.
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
    check_run_config(cfg)                   # the one check of the config: before anything is built or written
    cfg = apply_transition_budget(cfg)
    owns_group = init_from_environment(str(cfg.get("device", "cpu")), cfg.get("dist_timeout", DEFAULT_TIMEOUT_S))
    try:
        out = _output_dir(out_dir)
        if dist.is_initialized() and dist.get_rank() > 0:       # the other processes write nothing
            with Signals() as signals:
                return _train(cfg, out, signals)
        out.mkdir(parents=True, exist_ok=True)
        with RunLock(out), Signals() as signals:
            return _train(cfg, out, signals, on_start)
    except ProcessGroupLost:
        if "TORCHELASTIC_RUN_ID" in os.environ and threading.current_thread() is threading.main_thread():
            # torchrun sends SIGTERM to the remaining processes once one has failed: arriving while this one exits,
            # it would turn the exit code 4 into a death by SIGTERM (the process ends now in any case)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        raise
    finally:
        if owns_group:
            leave_process_group()


def _output_dir(out_dir) -> Path:
    if out_dir is not None:
        return Path(out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not running under @hydra.main
        return Path(os.getcwd())


def _train(cfg: DictConfig, out: Path, signals: Signals, on_start: Callable[[Path], None] | None = None) -> dict:
    """One process's part of the run: read the checkpoint, build, resume or start, iterate, write the outputs."""
    shard = TaskShard.of_process_group(cfg.algo.meta_batch_size)      # this process's tasks of every meta-batch
    writer = shard.is_writer
    if writer:
        clean_temp_files(out)
    # the saved config is read from disk: its targets must be trusted, or named by this command's own config
    state = read_checkpoint(out / CHECKPOINT, shard, cfg.resume, trust=trust_names(cfg.get("trust_targets")),
                            chosen=config_targets(cfg))
    if state is not None and state["iteration"] > cfg.iterations:
        # nothing to run, and finishing would rewrite the summary of a longer run as if it were this one
        raise ConfigError(f"iterations={cfg.iterations}, but {out / CHECKPOINT} already holds iteration "
                          f"{state['iteration']}: the run is past it and nothing was changed. Pass "
                          f"iterations >= {state['iteration']} to continue it, or resume=false (or another "
                          f"hydra.run.dir) to start afresh.")
    p = assemble(cfg, shard)
    run = Run(p, out, OmegaConf.to_container(cfg, resolve=True))
    algo, evaluator = p.algo, p.evaluator
    snapshot, bar, in_step, logger = None, None, False, None
    try:
        # resume from the checkpoint, or start afresh with the t = 0 evaluation
        signals.check()
        changes = None
        if state is not None:
            changes = run.load(state)
            if writer:
                truncate_csv_logs(out / "metrics", run.iteration)
        elif writer:
            archive_outputs(out)
        if writer and on_start is not None:
            on_start(out)
        if state is not None and writer:
            log.info("resumed from %s at iteration %d", run.ckpt_path, run.iteration)
        run.begin_segment(changes)
        logger = build_logger(cfg, out, resume_step=None if state is None else run.iteration) if writer else None
        pool = p.tasks.train_tasks          # a finite pool of training tasks (per-task logs), or None
        per_task = pool is not None and len(pool) <= MAX_PER_TASK_LOGS
        post_interval = int(cfg.get("adapted_return_interval", 1))     # absent from configs saved before it
        if state is None and writer:
            log_hparams(logger, cfg)
            log_evaluation(logger, evaluator, run.evaluate())
            run.save()
        # the other processes wait for rank 0's logger and t = 0 evaluation outside any collective (however long)
        shard.post_writer("ready")
        shard.wait_for_writer("ready", signals.check)
        if shard.distributed and writer:
            log.info("%d processes: each runs %s of the %d tasks of a meta-batch", shard.world_size,
                     "about " + str(shard.size) if shard.total % shard.world_size else shard.size, shard.total)

        run.segment_start = time.perf_counter()
        bar = tqdm(total=cfg.iterations, initial=run.iteration, desc=f"{algo.name}",
                   disable=not cfg.progress or not writer, dynamic_ncols=True)
        skips = 0
        while run.iteration < cfg.iterations:
            # one meta-iteration: B tasks, the algorithm's step, a batch at θ̃, the finiteness checks
            snapshot = run.state() if writer else None     # only rank 0 saves, or rolls back a skip
            signals.check()
            t, in_step = run.iteration + 1, True
            t0 = time.perf_counter()
            try:
                if shard.rank:      # for distributions that ignore the task streams: a generator of its own
                    torch.manual_seed(process_seed(cfg.seed, shard.rank, t))
                tasks = p.tasks.sample(algo.meta_batch_size, generator=p.task_rng)   # the same on every process
                p.train_sampler.set_tasks(shard.take(tasks))
                p.train_streams.begin(t, PHASES["step"])
                before = p.train_trajectories.transitions
                algo.begin_iteration(t, cfg.iterations)
                step = algo.step(p.train_sampler)
                # every process draws the same number of batches of its share: scaled to the whole meta-batch
                sampled = (p.train_trajectories.transitions - before) // shard.size * shard.total
                signals.check()
                p.train_streams.begin(t, PHASES["post"])
                batch = step.post_batch
                if batch is None and (t % post_interval == 0 or t == cfg.iterations):
                    # a diagnostic batch at θ̃, not counted in the training transitions; its own streams (the
                    # "post" phase), so sampling it or not changes no draw of the training batches
                    batch = p.train_sampler.sample(step.adaptation.theta)
                post = None if batch is None else sampled_return(batch, cfg.gamma)
                check_step(step, algo.w.data, post, p.hints.inner, p.hints.meta)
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
            else:           # the training metrics
                skips = 0
                run.iteration = t
                run.transitions += sampled
                pre = step.adaptation.history["return"][0]
                metrics = dict(step.metrics)          # means over the whole meta-batch, as the two below
                if post is not None:
                    metrics.update(shard.scalar_means({
                        "train/adapted_return": post,
                        "train/adapted_undiscounted_return": sampled_return(batch, cfg.gamma, discounted=False)}))
                if per_task:        # [B, 1 or 2]: pre (and post, on an iteration with the batch at θ̃)
                    per_task_returns = shard.gather(torch.stack([pre] if post is None else [pre, post], 1)).tolist()
                metrics["time/iter_ms"] = 1000 * (time.perf_counter() - t0)
                if logger is not None:
                    logger.log_metrics(metrics, step=t)
                    if per_task:
                        for i, (r0, *r1) in enumerate(per_task_returns):
                            j = task_index(tasks[i], pool)
                            logger.log_scalar(f"train/task_{j}/pre_adaptation_return", r0, step=t)
                            if r1:
                                logger.log_scalar(f"train/task_{j}/adapted_return", r1[0], step=t)
            in_step = False         # evaluate and checkpoint
            if t % cfg.eval_interval == 0 or t == cfg.iterations:
                if writer:
                    signals.check()         # an evaluation can be long: a signal that came meanwhile stops first
                    entry = run.evaluate()
                    log_evaluation(logger, evaluator, entry)
                    bar.set_postfix({evaluator.headline: f"{entry['mean'][evaluator.headline]:.3f}"})
                    shard.post_writer(f"evaluated/{t}")
                else:
                    shard.wait_for_writer(f"evaluated/{t}", signals.check)
            if t % cfg.checkpoint_interval == 0 or t == cfg.iterations:
                run.save()
            bar.update(1)
    except BaseException as err:
        try:
            run.stop(err, snapshot, signals, in_step)  # raises what says what was saved, for the errors it knows
        except BaseException as final:
            record_stop(final)                          # for the other processes of a job (PeerWatch)
            raise
        record_stop(err)
        raise
    finally:
        if bar is not None:
            bar.close()
        close_logger(logger)
        p.close()
    summary = run.finish() if writer else None
    shard.post_writer("finished")           # the figures and the summary: as long as they take
    shard.wait_for_writer("finished")
    if signals.received and writer:
        # every iteration was done: the final checkpoint, figures and summary are written in full and the run
        # ends as complete (exit 0) rather than as interrupted
        log.warning("signal %d received while the run wrote its final outputs: all %d iterations were done, so it "
                    "finished writing them; the run is complete", signals.signum, run.iteration)
    return shard.broadcast(summary)         # the other processes get rank 0's summary
