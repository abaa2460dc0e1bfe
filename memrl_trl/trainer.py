"""The meta-training loop: build the components from a Hydra config, train, evaluate exactly, write the run.

``train(cfg)`` is what ``train.py`` calls and what tests and notebooks import. A run directory receives
``summary.json`` (the contract in DESIGN.md), the scalar metrics through TorchRL's ``CSVLogger``
(``metrics/scalars/...``), ``figures/*.png`` and ``checkpoints/last.pt``. Starting again with the same run
directory resumes from the checkpoint; a resumed run ends with the same w as an uninterrupted one.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.checkpoint import load_checkpoint, save_checkpoint
from memrl_trl.envs.grid_navigation import ACTIONS
from memrl_trl.evaluation import evaluate
from memrl_trl.exact.oracle import ExactOracle
from memrl_trl.exact.tabular import TabularGrid
from memrl_trl.objectives.policy_gradient import sampled_return
from memrl_trl.plotting import plot_navigation, plot_reward_curves

__all__ = ["train", "build"]

log = logging.getLogger(__name__)

#: per-task training metrics are logged only for task sets this small (one CSV file per task and metric)
MAX_PER_TASK_LOGS = 16


def _output_dir(out_dir) -> Path:
    if out_dir is not None:
        return Path(out_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except ValueError:  # not running under @hydra.main
        return Path(os.getcwd())


def _check_run_config(cfg: DictConfig) -> None:
    for key in ("iterations", "eval_interval", "checkpoint_interval"):
        value = cfg[key]
        if int(value) != value or value < 1:
            raise ValueError(f"{key} must be an integer >= 1; got {value!r}.")
    if not 0.0 < cfg.gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1]; got {cfg.gamma!r}.")


def _instantiate(node, **kwargs):
    """``hydra.utils.instantiate``, but a component's own ValueError/TypeError reaches the user unwrapped."""
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as e:
        if isinstance(e.__cause__, (ValueError, TypeError)):
            raise e.__cause__ from None
        raise


def _check_device(cfg: DictConfig) -> None:
    """The run's device (top-level ``device``, read by ``env.device``): env, policy, batches, inner updates."""
    device = str(cfg.env.get("device", cfg.get("device", "cpu")))
    if torch.device(device).type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device} was asked for but torch sees no CUDA device "
                         f"(torch {torch.__version__}); run with device=cpu or install a CUDA build of torch.")


def build(cfg: DictConfig) -> dict:
    """Instantiate every component of a run from ``cfg`` (raises on bad input before anything runs).

    Returns a dict with ``tasks``, ``train_env``, ``eval_env``, ``policy``, ``algo``, ``tabular``,
    ``train_sampler``, ``eval_sampler``, ``eval_goals`` and ``task_rng``.
    """
    _check_run_config(cfg)
    _check_device(cfg)
    if cfg.get("num_threads"):
        torch.set_num_threads(int(cfg.num_threads))
    torch.manual_seed(cfg.seed)
    tasks = _instantiate(cfg.tasks)
    make_env = _instantiate(cfg.env)
    eval_goals = tasks.eval_goals()
    train_env = make_env(num_tasks=cfg.algo.meta_batch_size, seed=cfg.seed)
    eval_env = make_env(num_tasks=len(eval_goals), goals=eval_goals, seed=cfg.seed + 1)
    # the policy lives where the env does (env.device, which the config sets from the top-level `device`)
    policy = _instantiate(cfg.policy, num_actions=len(ACTIONS), obs_scale=float(train_env.size), seed=cfg.seed,
                          device=str(train_env.device))
    algo = _instantiate(cfg.algo)(policy=policy, inner=_instantiate(cfg.inner))
    tabular = TabularGrid.from_env(train_env, gamma=cfg.gamma)
    backend = cfg.get("sampler_backend", "collector")
    train_sampler = TrajectorySampler(train_env, policy, backend=backend)
    eval_sampler = TrajectorySampler(eval_env, policy, backend=backend)
    if cfg.get("exact", False):
        # exact=true: algorithms draw exact J_i (and its gradients) from the DP oracle instead of samples;
        # the samplers stay inside it for the sampled diagnostics.
        train_sampler = ExactOracle(tabular, policy, train_sampler)
        eval_sampler = ExactOracle(tabular, policy, eval_sampler)
    return {
        "tasks": tasks,
        "train_env": train_env,
        "eval_env": eval_env,
        "policy": policy,
        "algo": algo,
        "tabular": tabular,
        "train_sampler": train_sampler,
        "eval_sampler": eval_sampler,
        "eval_goals": eval_goals,
        "task_rng": torch.Generator().manual_seed(cfg.seed),
    }


def _truncate_csv_logs(root: Path, last_step: int) -> None:
    """Drop CSV rows logged after the checkpoint, so a resumed run does not log those iterations twice."""
    for f in root.rglob("*.csv"):
        rows = [r for r in f.read_text().splitlines() if r and int(r.split(",")[0]) <= last_step]
        f.write_text("".join(r + "\n" for r in rows))


def _goal_index(goal: torch.Tensor, goals: torch.Tensor) -> int:
    return int((goals == goal).all(-1).nonzero()[0, 0])


class _Run:
    """State of one run, with what a checkpoint needs to continue it exactly."""

    def __init__(self, cfg: DictConfig, out: Path):
        self.cfg, self.out = cfg, out
        self.parts = build(cfg)
        self.algo = self.parts["algo"]
        self.iteration = 0
        self.history: list[dict] = []
        self.ckpt_path = out / "checkpoints" / "last.pt"

    def state(self) -> dict:
        p = self.parts
        return {
            "iteration": self.iteration,
            "algo": self.algo.state_dict(),
            "rng": {
                "torch": torch.get_rng_state(),
                # on a GPU the policy samples from the CUDA generator: keep it too, for an exact resume
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None,
                "tasks": p["task_rng"].get_state(),
                "train_env": p["train_env"].rng.get_state(),
                "eval_env": p["eval_env"].rng.get_state(),
            },
            "history": list(self.history),
            "config": OmegaConf.to_container(self.cfg, resolve=True),
        }

    def load(self, state: dict) -> None:
        p = self.parts
        self.iteration = state["iteration"]
        self.algo.load_state_dict(state["algo"])
        torch.set_rng_state(state["rng"]["torch"])
        if state["rng"].get("cuda") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])
        p["task_rng"].set_state(state["rng"]["tasks"])
        p["train_env"].rng.set_state(state["rng"]["train_env"])
        p["eval_env"].rng.set_state(state["rng"]["eval_env"])
        self.history = list(state["history"])
        saved = dict(state["config"])
        now = OmegaConf.to_container(self.cfg, resolve=True)
        changed = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k) and k != "iterations")
        if changed:
            log.warning("resuming from %s with a changed config (%s); the run continues with the new values",
                        self.ckpt_path, ", ".join(changed))

    def save(self, state: dict | None = None) -> None:
        save_checkpoint(self.state() if state is None else state, self.ckpt_path)

    def evaluate(self) -> dict:
        p = self.parts
        entry = evaluate(self.algo, p["eval_sampler"], p["tabular"], p["eval_goals"], self.cfg.gamma)
        entry["iteration"] = self.iteration
        self.history.append(entry)
        return entry


def _log_eval(logger, entry: dict) -> None:
    if logger is None:
        return
    t = entry["iteration"]
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    logger.log_scalar("eval/normalized_adapted_return", mean(entry["normalized_adapted_return"]), step=t)
    logger.log_scalar("eval/normalized_meta_return", mean(entry["normalized_meta_return"]), step=t)
    logger.log_scalar("eval/sampled_adapted_return", mean(entry["sampled_adapted_return"]), step=t)
    if len(entry["goal"]) <= MAX_PER_TASK_LOGS:
        for i, (na, nm) in enumerate(zip(entry["normalized_adapted_return"], entry["normalized_meta_return"])):
            logger.log_scalar(f"eval/task_{i}/normalized_adapted_return", na, step=t)
            logger.log_scalar(f"eval/task_{i}/normalized_meta_return", nm, step=t)


def _summary(run: _Run, wall_time: float) -> dict:
    last = run.history[-1]
    n = len(last["goal"])
    tasks = [
        {key: last[key][i] for key in ("goal", "optimal_return", "meta_return", "adapted_return",
                                        "normalized_adapted_return", "normalized_meta_return",
                                        "sampled_adapted_return", "inner_steps")}
        for i in range(n)
    ]
    return {
        "algo": run.algo.name,
        "iterations": run.iteration,
        "wall_time_s": round(wall_time, 3),
        "seed": int(run.cfg.seed),
        "tasks": tasks,
        "normalized_adapted_return_mean": sum(last["normalized_adapted_return"]) / n,
        "normalized_meta_return_mean": sum(last["normalized_meta_return"]) / n,
        "normalized_adapted_return_min": min(last["normalized_adapted_return"]),
        "initial": {
            "normalized_adapted_return_mean": sum(run.history[0]["normalized_adapted_return"]) / n,
            "normalized_meta_return_mean": sum(run.history[0]["normalized_meta_return"]) / n,
        },
    }


def train(cfg: DictConfig, out_dir: str | os.PathLike | None = None) -> dict:
    """Run (or resume) one meta-training experiment and return its summary.

    Args:
        cfg: the composed config (``conf/config.yaml``).
        out_dir: the run directory; defaults to Hydra's output dir, or the working directory outside Hydra.

    Returns:
        the summary dict also written to ``summary.json``.
    """
    out = _output_dir(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = _Run(cfg, out)
    p, algo = run.parts, run.algo
    logger = instantiate(cfg.logger)(log_dir=str(out)) if cfg.get("logger") else None
    train_goals = p["tasks"].train_goals
    per_task = len(train_goals) <= MAX_PER_TASK_LOGS
    wall_before = 0.0

    if cfg.resume and run.ckpt_path.exists():
        state = load_checkpoint(run.ckpt_path)
        run.load(state)
        wall_before = state.get("wall_time_s", 0.0)
        _truncate_csv_logs(out / "metrics", run.iteration)
        log.info("resumed from %s at iteration %d", run.ckpt_path, run.iteration)
    else:
        if logger is not None:
            logger.log_hparams(cfg)
        _log_eval(logger, run.evaluate())

    start = time.perf_counter()
    snapshot = run.state()
    bar = tqdm(total=cfg.iterations, initial=run.iteration, desc=f"{algo.name}", disable=not cfg.progress,
               dynamic_ncols=True)
    try:
        while run.iteration < cfg.iterations:
            snapshot = run.state()
            t0 = time.perf_counter()
            goals = p["tasks"].sample(algo.meta_batch_size, generator=p["task_rng"])
            p["train_sampler"].set_tasks(goals)
            step = algo.step(p["train_sampler"])
            post = sampled_return(p["train_sampler"].sample(step.adaptation.theta), cfg.gamma)
            run.iteration += 1
            t = run.iteration
            pre = step.adaptation.history["return"][0]
            metrics = dict(step.metrics)
            metrics["train/adapted_return"] = float(post.mean())
            metrics["time/iter_ms"] = 1000 * (time.perf_counter() - t0)
            if logger is not None:
                logger.log_metrics(metrics, step=t)
                if per_task:
                    for g, r0, r1 in zip(goals, pre.tolist(), post.tolist()):
                        j = _goal_index(g, train_goals)
                        logger.log_scalar(f"train/task_{j}/pre_adaptation_return", r0, step=t)
                        logger.log_scalar(f"train/task_{j}/adapted_return", r1, step=t)
            if t % cfg.eval_interval == 0 or t == cfg.iterations:
                entry = run.evaluate()
                _log_eval(logger, entry)
                bar.set_postfix(norm_adapted=f"{sum(entry['normalized_adapted_return']) / len(entry['goal']):.3f}")
            if t % cfg.checkpoint_interval == 0 or t == cfg.iterations:
                run.save()
            bar.update(1)
    except KeyboardInterrupt:
        # Keep the last complete iteration: the snapshot was taken before the interrupted one began.
        run.save(snapshot)
        log.warning("interrupted; saved iteration %d to %s (run again with the same run dir to resume)",
                    snapshot["iteration"], run.ckpt_path)
        raise
    finally:
        bar.close()
        p["train_sampler"].close()
        p["eval_sampler"].close()

    wall_time = wall_before + time.perf_counter() - start
    state = run.state()
    state["wall_time_s"] = wall_time
    run.save(state)
    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    plot_navigation(run.history[0], run.history[-1], p["train_env"].size, figures / "navigation.png")
    plot_reward_curves(run.history, figures / "reward_curves.png")
    summary = _summary(run, wall_time)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "eval_history.json").write_text(json.dumps(run.history))
    log.info("normalized adapted return %.3f (meta %.3f) after %d iterations in %.1fs; run dir %s",
             summary["normalized_adapted_return_mean"], summary["normalized_meta_return_mean"],
             run.iteration, wall_time, out)
    return summary
