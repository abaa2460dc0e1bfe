"""The state of one run and what it writes: its checkpoint (saved, checked, restored), its config history, the
evaluations it logs, what it saves when it stops early, and its summary and figures at the end.

:class:`Run` holds what :func:`~memrl_trl.trainer.train` needs to continue a run exactly (the iteration, w and the
meta-optimizer, every random generator, the evaluation history, the wall time and the sampled transitions), and
only rank 0 (``shard.is_writer``) writes. :func:`~memrl_trl.resume.read_checkpoint` reads and checks the
checkpoint to resume from; :meth:`Run.stop` turns what stopped a run (a signal, a divergence, a lost process) into
the error that says what was saved.
"""

from __future__ import annotations

import copy
import logging
import os
import socket
import time
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from memrl_trl.checkpoint import CheckpointError, save_checkpoint
from memrl_trl.distributed import ProcessGroupLost, peer_watch
from memrl_trl.envs.family import SupportsFigures, flat_task_fields, random_generators
from memrl_trl.interrupts import RunInterrupted, Signals, SignalStop
from memrl_trl.plotting import plot_inner_step_curves, plot_learning_curve
from memrl_trl.resume import AFRESH, dotted_key
from memrl_trl.rundir import config_changes, describe_changes, write_json
from memrl_trl.validation import NonFiniteError, all_finite, check_evaluation, describe_nonfinite

if TYPE_CHECKING:
    from memrl_trl.build import RunComponents

__all__ = ["CHECKPOINT", "MAX_PER_TASK_LOGS", "Run", "log_evaluation"]

log = logging.getLogger(__name__)

#: the checkpoint of a run directory
CHECKPOINT = Path("checkpoints") / "last.pt"
#: per-task metrics are logged only for task sets this small (one CSV file per task and metric)
MAX_PER_TASK_LOGS = 16
def log_evaluation(logger, evaluator, entry: dict) -> None:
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


class Run:
    """State of one run in ``out``, with what a checkpoint needs to continue it exactly.

    Args:
        parts: the run's components (:func:`~memrl_trl.build.build`).
        out: the run directory.
        config: the run's config, resolved to plain containers (what checkpoints and the config history record).
    """

    def __init__(self, parts: RunComponents, out: Path, config: dict):
        self.parts, self.out, self.config = parts, out, config
        self.algo = parts.algo
        self.shard = parts.shard
        self.writer = self.shard.is_writer          # rank 0 alone evaluates and writes the run directory
        self.iteration = 0
        self.history: list[dict] = []
        self.ckpt_path = out / CHECKPOINT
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
            "config": copy.deepcopy(self.config),
            "config_history": list(self.config_history),
            "skipped_iterations": list(self.skipped),
            "wall_time_s": self.wall_time(),
            "train_transitions": self.transitions,
        }

    def _check_fits(self, state: dict, changes: dict) -> None:
        """Refuse a checkpoint whose w does not fit this config's policy, naming the entry and the shapes."""
        theirs = {dotted_key(k): tuple(v.shape) for k, v in state["algo"]["w"].items(True, True)}
        mine = {dotted_key(k): tuple(v.shape) for k, v in self.algo.w.data.items(True, True)}
        if theirs == mine:
            return
        key = next(k for k in sorted(set(theirs) | set(mine)) if theirs.get(k) != mine.get(k))
        shape = {k: list(d[key]) if key in d else "absent" for k, d in (("saved", theirs), ("now", mine))}
        changed = describe_changes({k: v for k, v in changes.items() if k != "iterations"})
        raise CheckpointError(
            f"{self.ckpt_path} does not fit this run's policy: w[{key}] has shape {shape['saved']} in the checkpoint "
            f"but {shape['now']} in this config (config values changed since it was written: {changed}). Resume "
            f"with the checkpoint's values of those keys. {AFRESH}")

    def load(self, state: dict) -> dict:
        """Continue from ``state``; returns the config changes since it was written (``config_changes``)."""
        p = self.parts
        changes = config_changes(state["config"], self.config)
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
                f"changed since it was written: {describe_changes(changes)}. {AFRESH}") from None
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
            record["config"] = copy.deepcopy(self.config)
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

    def save_last_complete(self, snapshot: dict | None, signals: Signals) -> int | None:
        """Save ``snapshot`` (the state before the iteration that was cut short) unless the checkpoint is as new;
        returns the iteration the checkpoint holds. Signals are only recorded meanwhile."""
        signals.saving = True
        try:
            if snapshot is not None and (self.saved_iteration is None or snapshot["iteration"] > self.saved_iteration):
                self.save(snapshot)
        finally:
            signals.saving = False
        return self.saved_iteration

    def evaluate(self) -> dict:
        p = self.parts
        ev = p.evaluator
        entry = ev(self.algo, p.eval_sampler, p.eval_tasks, iteration=self.iteration)
        check_evaluation(entry, ev.headline, p.hints.inner)
        self.history.append(entry)
        return entry

    def stop(self, err: BaseException, snapshot: dict | None, signals: Signals, in_step: bool) -> None:
        """What stopped the run (``err``, raised during an iteration's step when ``in_step``, else during an
        evaluation or a save): save the last complete iteration (``snapshot``) and raise the error that says what
        the checkpoint holds and how to go on. Returns (for the caller to re-raise ``err``) when ``err`` is none of
        a signal, a divergence or a lost process, or a KeyboardInterrupt that no handler of ours saw."""
        lost = self._peer_lost(signals)
        if lost is not None:
            err = lost
        elif isinstance(err, (SignalStop, KeyboardInterrupt)) or signals.received:
            saved = self.save_last_complete(snapshot, signals)
            if not signals.received:
                # a KeyboardInterrupt that no handler of ours saw (train() off the main thread, or raised by code)
                log.warning("interrupted; saved iteration %s to %s (run again with the same run dir to resume)",
                            saved, self.ckpt_path)
                return
            interrupted = RunInterrupted(signals.signum, saved, self.ckpt_path)
            if self.writer:
                log.warning("%s", interrupted)
            else:
                log.warning("signal %d received: this process stops; rank 0 saves the run", signals.signum)
            raise interrupted from (None if isinstance(err, SignalStop) else err)
        if isinstance(err, NonFiniteError):
            t = self.iteration + 1 if in_step else self.iteration
            where = f"iteration {t}" if in_step else f"the evaluation at iteration {t}"
            saved = self.save_last_complete(snapshot, signals)
            if not self.writer:
                kept = "rank 0 keeps the last finite iteration in its checkpoint; fix the step size and run again"
            elif saved is None:
                kept = "nothing was saved (no iteration was complete); fix the step size and run again"
            else:
                kept = (f"{self.ckpt_path} holds iteration {saved}, the last finite state: fix the step size and "
                        f"run again with the same run dir to resume from it (the change is recorded in "
                        f"config_history.json)")
            skip = "" if self.config.get("on_nonfinite", "stop") == "skip" or not in_step else \
                ", or pass on_nonfinite=skip to drop such iterations"
            raise NonFiniteError(f"{where}: {err} The run stopped; {kept}{skip}.") from None
        if isinstance(err, ProcessGroupLost):
            saved = self.save_last_complete(snapshot, signals)
            kept = "" if not self.writer else \
                " Nothing was saved." if saved is None else \
                (f" {self.ckpt_path} holds iteration {saved}: run the same command again to resume from it (with "
                 f"any number of processes).")
            raise ProcessGroupLost(f"{err}{kept}") from None

    def _peer_lost(self, signals: Signals) -> ProcessGroupLost | None:
        """After a signal in a job of several processes: the loss of a process that made torchrun send it (its
        SIGTERM to the remaining processes once one failed), or None for a signal to the job itself."""
        watch = peer_watch()
        if not (signals.received and self.shard.distributed and watch is not None):
            return None
        gone = watch.lost_peer()
        if gone is None:
            return None
        return ProcessGroupLost(f"process {self.shard.rank} of {self.shard.world_size} lost {gone} of this job, "
                                f"hence the signal {signals.signum} it received. Another process stopped; its own "
                                f"log says why.")

    def summary(self, wall_time: float) -> dict:
        """The run's summary: per evaluation task its parameters and returns, and the means over tasks."""
        ev = self.parts.evaluator
        last, first = self.history[-1], self.history[0]
        fields = list(flat_task_fields(self.parts.eval_tasks))      # the entry's task fields, named as it names them
        keys = [k for k in ev.per_task_keys + tuple(k + "_ci95" for k in ev.per_task_keys) if k in last]
        n = len(last[ev.headline])
        tasks = [{key: last[key][i] for key in fields + keys} for i in range(n)]

        def means(entry: dict) -> dict:
            return {(k[:-5] + "_mean_ci95" if k.endswith("_ci95") else k + "_mean"): v
                    for k, v in entry["mean"].items()}

        summary = {
            "algo": self.algo.name,
            "iterations": self.iteration,
            "wall_time_s": round(wall_time, 3),
            "train_transitions": self.transitions,
            "train_transitions_per_s": round(self.transitions / wall_time, 1) if wall_time > 0 else None,
            "seed": int(self.config["seed"]),
            "evaluator": ev.name,
            "repeats": last["repeats"],
            "headline_metric": f"{ev.headline}_mean",
            "tasks": tasks,
            **means(last),
            f"{ev.headline}_min": min(last[ev.headline]),
            "initial": {k: v for k, v in means(first).items() if not k.endswith("_ci95")},
        }
        if self.skipped:
            summary["skipped_iterations"] = list(self.skipped)      # on_nonfinite=skip dropped these
        return summary

    def finish(self) -> dict:
        """Save the final checkpoint and write the figures, ``summary.json`` and ``eval_history.json`` (rank 0);
        returns the summary."""
        out, evaluator = self.out, self.parts.evaluator
        state = self.state()
        wall_time = state["wall_time_s"]
        self.save(state)
        figures = out / "figures"
        figures.mkdir(exist_ok=True)
        plot_inner_step_curves(self.history[0], self.history[-1], figures / "adaptation.png")
        plot_learning_curve(self.history, evaluator.headline, figures / "learning_curve.png")
        if isinstance(self.parts.eval_env, SupportsFigures):
            self.parts.eval_env.plot_run(self.history, figures)
        summary = self.summary(wall_time)
        write_json(out / "summary.json", summary, indent=2)
        write_json(out / "eval_history.json", self.history)
        log.info("%s %.3f (before adaptation %.3f) after %d iterations in %.1fs; run dir %s: figures in %s, "
                 "summary in %s", evaluator.headline, summary[summary["headline_metric"]],
                 summary[evaluator.headline.replace("adapted", "meta") + "_mean"], self.iteration, wall_time, out,
                 figures, out / "summary.json")
        return summary
