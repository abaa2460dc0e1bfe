"""The meta-training loop: build the components from a Hydra config, train, evaluate, write the run.

``train(cfg)`` is what ``train.py`` calls and what tests and notebooks import. It knows no task family: the env,
the task sampler, the policy, the algorithm and the evaluator come from the config, and what a family offers
beyond the contract of :mod:`memrl_trl.envs.family` (an exact model, its own figures) is reached through the env.
A run directory receives ``summary.json``, the scalar metrics through TorchRL's loggers (``metrics/...``),
``figures/*.png``, ``eval_history.json`` and ``checkpoints/last.pt``. Starting again with the same run directory
resumes from the checkpoint; a resumed run ends with the same w as an uninterrupted one.
"""

from __future__ import annotations

import inspect
import json
import logging
import os
import time
from pathlib import Path

import torch
from hydra.errors import InstantiationException
from hydra.utils import get_method, instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm.auto import tqdm

from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from memrl_trl.envs.family import env_facts, flat_task_fields, random_generators, task_index
from memrl_trl.objectives.policy_gradient import sampled_return
from memrl_trl.plotting import plot_inner_step_curves, plot_learning_curve

__all__ = ["train", "build", "build_policy"]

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


def build(cfg: DictConfig) -> dict:
    """Instantiate every component of a run from ``cfg`` (raises on bad input before anything runs).

    Returns a dict with ``tasks`` (the task sampler), ``eval_tasks``, ``train_env``, ``eval_env``, ``policy``,
    ``algo``, ``evaluator``, ``train_sampler``, ``eval_sampler`` and ``task_rng``.
    """
    _check_run_config(cfg)
    _check_device(cfg)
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
    train_env = make_env(num_tasks=int(B), seed=cfg.seed)
    tasks.check(train_env)
    eval_tasks = tasks.eval_tasks()
    eval_env = make_env(num_tasks=len(eval_tasks), seed=cfg.seed + 1)
    eval_env.set_task(eval_tasks)
    policy = build_policy(cfg, train_env, cfg.seed)
    algo = _instantiate(cfg.algo)(policy=policy, inner=_instantiate(cfg.inner))
    backend = cfg.get("sampler_backend", "collector")
    train_sampler = TrajectorySampler(train_env, policy, backend=backend)
    eval_sampler = TrajectorySampler(eval_env, policy, backend=backend)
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
    return {
        "tasks": tasks,
        "eval_tasks": eval_tasks,
        "train_env": train_env,
        "eval_env": eval_env,
        "policy": policy,
        "algo": algo,
        "evaluator": evaluator,
        "train_sampler": train_sampler,
        "eval_sampler": eval_sampler,
        "task_rng": torch.Generator().manual_seed(cfg.seed),
    }


def _truncate_csv_logs(root: Path, last_step: int) -> None:
    """Drop CSV rows logged after the checkpoint, so a resumed run does not log those iterations twice."""
    for f in root.rglob("*.csv"):
        rows = [r for r in f.read_text().splitlines() if r and int(r.split(",")[0]) <= last_step]
        f.write_text("".join(r + "\n" for r in rows))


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
                "train_env": [g.get_state() for g in random_generators(p["train_env"])],
                "eval_env": [g.get_state() for g in random_generators(p["eval_env"])],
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
        for name in ("train_env", "eval_env"):
            saved = state["rng"][name]
            saved = [saved] if isinstance(saved, torch.Tensor) else saved     # checkpoints of one env generator
            for g, s in zip(random_generators(p[name]), saved):
                g.set_state(s)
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
        entry = p["evaluator"](self.algo, p["eval_sampler"], p["eval_tasks"], iteration=self.iteration)
        self.history.append(entry)
        return entry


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
    ev = run.parts["evaluator"]
    last, first = run.history[-1], run.history[0]
    fields = list(flat_task_fields(run.parts["eval_tasks"]))      # the entry's task fields, named as it names them
    keys = [k for k in ev.per_task_keys + tuple(k + "_ci95" for k in ev.per_task_keys) if k in last]
    n = len(last[ev.headline])
    tasks = [{key: last[key][i] for key in fields + keys} for i in range(n)]

    def means(entry: dict) -> dict:
        return {(k[:-5] + "_mean_ci95" if k.endswith("_ci95") else k + "_mean"): v for k, v in entry["mean"].items()}

    summary = {
        "algo": run.algo.name,
        "iterations": run.iteration,
        "wall_time_s": round(wall_time, 3),
        "seed": int(run.cfg.seed),
        "evaluator": ev.name,
        "repeats": last["repeats"],
        "headline_metric": f"{ev.headline}_mean",
        "tasks": tasks,
        **means(last),
        f"{ev.headline}_min": min(last[ev.headline]),
        "initial": {k: v for k, v in means(first).items() if not k.endswith("_ci95")},
    }
    return summary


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
    pool = p["tasks"].train_tasks          # a finite pool of training tasks (per-task logs), or None
    per_task = pool is not None and len(pool) <= MAX_PER_TASK_LOGS
    evaluator = p["evaluator"]
    wall_before = 0.0

    if cfg.resume and run.ckpt_path.exists():
        try:
            state = load_checkpoint(run.ckpt_path)
        except CheckpointError as err:
            raise CheckpointError(f"{err} To start this run afresh instead, pass resume=false or another "
                                  "hydra.run.dir.") from None
        run.load(state)
        wall_before = state.get("wall_time_s", 0.0)
        _truncate_csv_logs(out / "metrics", run.iteration)
        log.info("resumed from %s at iteration %d", run.ckpt_path, run.iteration)
    else:
        if logger is not None:
            logger.log_hparams(cfg)
        _log_eval(logger, evaluator, run.evaluate())

    start = time.perf_counter()
    snapshot = run.state()
    bar = tqdm(total=cfg.iterations, initial=run.iteration, desc=f"{algo.name}", disable=not cfg.progress,
               dynamic_ncols=True)
    try:
        while run.iteration < cfg.iterations:
            snapshot = run.state()
            t0 = time.perf_counter()
            tasks = p["tasks"].sample(algo.meta_batch_size, generator=p["task_rng"])
            p["train_sampler"].set_tasks(tasks)
            step = algo.step(p["train_sampler"])
            batch = p["train_sampler"].sample(step.adaptation.theta)
            post = sampled_return(batch, cfg.gamma)
            run.iteration += 1
            t = run.iteration
            pre = step.adaptation.history["return"][0]
            metrics = dict(step.metrics)
            metrics["train/adapted_return"] = float(post.mean())
            undiscounted = sampled_return(batch, cfg.gamma, discounted=False)
            metrics["train/adapted_undiscounted_return"] = float(undiscounted.mean())
            metrics["time/iter_ms"] = 1000 * (time.perf_counter() - t0)
            if logger is not None:
                logger.log_metrics(metrics, step=t)
                if per_task:
                    for i, (r0, r1) in enumerate(zip(pre.tolist(), post.tolist())):
                        j = task_index(tasks[i], pool)
                        logger.log_scalar(f"train/task_{j}/pre_adaptation_return", r0, step=t)
                        logger.log_scalar(f"train/task_{j}/adapted_return", r1, step=t)
            if t % cfg.eval_interval == 0 or t == cfg.iterations:
                entry = run.evaluate()
                _log_eval(logger, evaluator, entry)
                bar.set_postfix({evaluator.headline: f"{entry['mean'][evaluator.headline]:.3f}"})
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
    plot_inner_step_curves(run.history[0], run.history[-1], figures / "adaptation.png")
    plot_learning_curve(run.history, evaluator.headline, figures / "learning_curve.png")
    family_figures = getattr(p["eval_env"], "plot_run", None)
    if callable(family_figures):
        family_figures(run.history, figures)
    summary = _summary(run, wall_time)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "eval_history.json").write_text(json.dumps(run.history))
    log.info("%s %.3f (before adaptation %.3f) after %d iterations in %.1fs; run dir %s", evaluator.headline,
             summary[summary["headline_metric"]], summary[evaluator.headline.replace("adapted", "meta") + "_mean"],
             run.iteration, wall_time, out)
    return summary
