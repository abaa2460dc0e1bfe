"""Adaptation curves of a trained run: ``python -m memrl_trl.evaluate RUN_DIR [overrides]``.

Loads ``RUN_DIR/checkpoints/last.pt`` (the run's resolved ``config`` and the algorithm state with ``w``),
rebuilds the run's components, and measures how well the algorithm's own adaptation (for MEMRL, the inner
solver of Algorithm 1, step 6, anchored at the starting point) turns a starting point into a policy for
each task of a task set: the return after k = 0, 1, ..., ``max_steps`` inner steps (k = 0 is the starting point
itself; k = K is what training used; k > K shows what further steps give), averaged over ``repeats``
independent adaptations. The run's evaluator scores the points (``eval.evaluator`` picks another): ``exact``
gives the exact normalized return J_i(θ_i^k) / J*_i (tabular families; only the adaptation samples), ``sampled``
the discounted and undiscounted returns of fresh episodes, with 95% confidence intervals over the repeats.

Overrides:

* run-config keys, applied to the checkpoint's config: ``key=value`` dot paths (``tasks.num_eval_tasks=24``,
  ``inner.beta=0.05``) or a config group by name (``tasks=uniform``, ``inner=adam``: ``conf/<group>/<name>.yaml``
  replaces that node); a key the run's config lacks is refused (a typo) unless written ``+key=value``;
* evaluation options under ``eval.``:

  ``eval.max_steps`` (default 2K), ``eval.repeats`` (3), ``eval.goals`` (which task set, whatever the family's
  task fields; the name is kept from the grid: ``eval``: the task sampler's evaluation tasks, e.g. the held-out
  goals of ``tasks=uniform``, less any task the run itself trained on (logged; counted in the JSON's
  ``dropped_training_tasks``); or ``train``: its finite training pool),
  ``eval.evaluator`` (``exact`` or ``sampled``; default: the run's), ``eval.episodes`` (sampled: fresh episodes
  per task and point; default: the env's D), ``eval.init`` (``run``: the checkpoint's w;
  ``random``: a fresh initialisation of the same policy, one per repeat; or another run directory, whose w is
  adapted by this run's algorithm), ``eval.seed`` (the run's seed), ``eval.out`` (``RUN_DIR/eval``),
  ``eval.name`` (``adaptation_curve``).

The saved config is a recipe that rebuilding the run hands to Hydra, so it is checked first
(:mod:`memrl_trl.trust`): its targets (``_target_``) may name the package, ``torch.optim``, ``torch.nn``,
``torch.distributions``, ``torchrl`` and ``tensordict`` only; ``--trust-target NAME`` (repeatable) trusts a module
of yours (``--trust-target mymodule`` admits ``mymodule.Env``). Anything else is refused with exit code 2, naming
the key and the target, before anything is built.

Writes ``<eval.out>/<eval.name>.json`` and ``.png`` and returns the JSON dict: ``tasks`` holds every task field
(:func:`~memrl_trl.envs.family.flat_task_fields`); ``goals`` (the first field: the grid's goals), ``goals_set`` and
the ``*_per_goal`` / ``*_min_over_goals`` keys keep the names that result readers use, one entry per task.

>>> python -m memrl_trl.evaluate outputs/2026-12-13/17-00-00 tasks=uniform eval.max_steps=32   # doctest: +SKIP
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Iterable
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase

from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.checkpoint import load_checkpoint
from memrl_trl.cli import CONFIG_DIR as CONF_DIR  # the packaged configs in a wheel install
from memrl_trl.cli import EXIT_DIVERGED, EXIT_REFUSED
from memrl_trl.envs.family import as_tasks, flat_task_fields
from memrl_trl.evaluators import adaptation_iterates, curve_points
from memrl_trl.run_overrides import apply_overrides, parse_overrides
from memrl_trl.rundir import write_json
from memrl_trl.stats import mean_ci95
from memrl_trl.trust import UntrustedTarget, check_saved_config, trust_names
from memrl_trl.validation import NonFiniteError

__all__ = ["adaptation_curve", "evaluate_run", "load_run", "load_w", "main", "parse_overrides", "random_init"]

log = logging.getLogger(__name__)


def adaptation_curve(algo, source, tabular, tasks, max_steps: int) -> torch.Tensor:
    """Exact normalized returns J_i(θ_i^k) / J*_i along one adaptation of ``algo`` from its current w.

    Args:
        algo: a :class:`~memrl_trl.meta.MetaAlgorithm` (its ``adapt`` is the adaptation measured).
        source: a sampler (or exact oracle) with ``len(tasks)`` tasks.
        tabular: the tabular model of the env (the env's ``exact_model``), for exact J and J*; it reads the task
            fields it needs from ``tasks``.
        tasks: task parameters ``[N]`` (a TensorDict of any fields; a bare tensor is taken as the ``goal`` field).
        max_steps: the last k of the curve.

    Returns:
        ``[max_steps + 1, N]``: row k holds every task's normalized return after k inner steps. A task that
        stops early (the ν rule) keeps its last value.
    """
    tasks = as_tasks(tasks)
    source.set_tasks(tasks)
    j_star = tabular.optimal_return(tasks)
    points, _ = adaptation_iterates(algo, source, max_steps)
    with torch.no_grad():
        return torch.stack([tabular.expected_return(tabular.policy_probs(algo.policy, p), tasks) / j_star
                            for p in curve_points(points, max_steps)])


def _members(tasks: TensorDictBase, pool: TensorDictBase) -> torch.Tensor:
    """``[N]`` bool: task i of ``tasks`` equals some task of ``pool`` in every field (False when the fields differ)."""
    keys = set(tasks.keys(True, True))
    if keys != set(pool.keys(True, True)):
        return torch.zeros(len(tasks), dtype=torch.bool)
    same = torch.ones(len(tasks), len(pool), dtype=torch.bool)
    for key in keys:
        a, b = tasks[key].reshape(len(tasks), -1), pool[key].reshape(len(pool), -1).to(tasks[key].dtype)
        same &= (a[:, None, :] == b[None, :, :]).all(-1)
    return same.any(-1)


def _exclude_run_training_tasks(task_sampler, run_config) -> tuple[TensorDictBase, int]:
    """The evaluation tasks of ``task_sampler`` (``eval.goals=eval``), without the tasks the run trained on.

    A held-out set (one that is not the sampler's own training pool, e.g. ``tasks=uniform``'s held-out cells) may
    still hold a task of the run's own training pool when the run trained on another task sampler (the paper's
    goals include (-4, 3), a held-out cell of ``tasks=uniform``): such a task is not held out for this run, so it
    is dropped, and how many were is logged and returned. Evaluating on the training tasks themselves (the paper's
    sampler, whose evaluation tasks are its training tasks) drops nothing; nor does a run whose sampler drew fresh
    tasks every meta-batch (no finite pool to compare with).
    """
    from hydra.utils import instantiate

    tasks = task_sampler.eval_tasks()
    own = task_sampler.train_tasks
    if own is not None and bool(_members(tasks, own).all()):
        return tasks, 0                                   # evaluation on the training tasks, not held out
    trained = instantiate(OmegaConf.create(run_config).tasks).train_tasks
    if trained is None:
        return tasks, 0
    seen = _members(tasks, trained)
    dropped = int(seen.sum())
    if dropped == len(tasks):
        raise ValueError(f"every one of the {len(tasks)} held-out evaluation tasks is a task this run trained on; "
                         "choose other tasks (e.g. raise tasks.num_eval_tasks, or another tasks.split_seed), or "
                         "evaluate on the training tasks with eval.goals=train.")
    if dropped:
        log.info("held-out evaluation: dropped %d of the %d evaluation tasks that this run trained on (%s); "
                 "%d remain", dropped, len(tasks), flat_task_fields(tasks[seen]), len(tasks) - dropped)
    return tasks[~seen], dropped


def load_run(run_dir: str | os.PathLike, overrides: list[str] = (), *,
             trust_targets: Iterable[str] = ()) -> tuple[DictConfig, dict]:
    """The run's config (with ``overrides`` applied) and its checkpoint state.

    The saved config is checked before anything uses it (:func:`~memrl_trl.trust.check_saved_config`): it may name
    targets under the package and the libraries it builds on, and under the names in ``trust_targets`` only;
    otherwise :class:`~memrl_trl.trust.UntrustedTarget` is raised. ``overrides`` are the caller's own choice.
    """
    ckpt = Path(run_dir) / "checkpoints" / "last.pt"
    if not ckpt.exists():
        raise FileNotFoundError(f"{ckpt} not found: pass the directory of a run made by train.py "
                                f"(it holds checkpoints/last.pt).")
    state = load_checkpoint(ckpt)
    if "config" not in state or "algo" not in state or "w" not in state["algo"]:
        raise ValueError(f"{ckpt} does not hold a run's 'config' and 'algo' state with 'w'.")
    check_saved_config(state["config"], str(ckpt), trust=trust_names(trust_targets))
    cfg = apply_overrides(OmegaConf.create(state["config"]), list(overrides))
    return cfg, state


def load_w(algo, w: TensorDictBase) -> None:
    """Put the parameters ``w`` (a run's checkpoint, a random init) into ``algo``'s meta-parameters, in place."""
    mine = algo.w.data
    shapes = {k: tuple(v.shape) for k, v in mine.items(True, True)}
    theirs = {k: tuple(v.shape) for k, v in w.items(True, True)}
    if shapes != theirs:
        raise ValueError("the starting point's parameters do not fit this run's policy (different keys or "
                         "shapes, e.g. another policy.hidden); evaluate a run with the same policy config.")
    mine.update_(w)


def random_init(cfg: DictConfig, env, seed: int) -> TensorDictBase:
    """A fresh initialisation of the run's policy (``eval.init=random``), drawn from ``seed``."""
    from memrl_trl.build import build_policy

    return TensorDict.from_module(build_policy(cfg, env, seed)).data


def _aggregate(curves: torch.Tensor, metric: str) -> dict:
    """Means, spreads and CIs of curves ``[repeats, k, N]`` of one metric, under ``<metric>_*`` keys."""
    per_task = curves.mean(0)                          # [k, N]
    mean_over_tasks = curves.mean(-1)                  # [repeats, k]
    R = curves.shape[0]
    cis = [list(mean_ci95(mean_over_tasks[:, k].tolist())[1:]) for k in range(curves.shape[1])]
    # the "goal" in the key names is every task (any family), kept for the readers of results
    return {
        f"{metric}_mean": mean_over_tasks.mean(0).tolist(),
        f"{metric}_std_over_repeats": (mean_over_tasks.std(0) if R > 1 else torch.zeros(curves.shape[1])).tolist(),
        f"{metric}_ci95_over_repeats": [[c[0] for c in cis], [c[1] for c in cis]],
        f"{metric}_min_over_goals": per_task.min(-1).values.tolist(),
        f"{metric}_per_goal": per_task.T.tolist(),                           # [N][k]
        f"{metric}_per_repeat": mean_over_tasks.tolist(),                    # [repeats][k]
        f"{metric}_per_repeat_per_goal": curves.transpose(1, 2).tolist(),   # [repeats][N][k]
    }


def evaluate_run(run_dir: str | os.PathLike, overrides: list[str] = (), *, trust_targets: Iterable[str] = ()) -> dict:
    """Adaptation curves of the run in ``run_dir``; writes JSON and a figure (see the module docstring).

    ``trust_targets``: modules (or targets) beyond the package's own whose targets the saved configs of
    ``run_dir`` and of ``eval.init=OTHER_RUN`` may name (:func:`load_run`); raises
    :class:`~memrl_trl.trust.UntrustedTarget` for any other before anything is built.
    """
    from hydra.utils import instantiate

    from memrl_trl.build import build, env_factory
    from memrl_trl.plotting import plot_adaptation_curves

    run_overrides, opts = parse_overrides(list(overrides))
    if opts["evaluator"] is not None:
        run_overrides.append(f"evaluator={opts['evaluator']}")
    cfg, state = load_run(run_dir, run_overrides, trust_targets=trust_targets)
    if "evaluator" not in cfg:      # a run from before evaluators were configurable: exact, as it was then
        cfg.evaluator = OmegaConf.load(CONF_DIR / "evaluator" / "exact.yaml")
    seed = int(cfg.seed if opts["seed"] is None else opts["seed"])
    parts = build(cfg)
    parts.close()           # the run's samplers: the curves use a sampler of their own, on the chosen tasks
    algo, policy, task_sampler = parts.algo, parts.policy, parts.tasks
    K = int(algo.inner.steps)
    max_steps = 2 * K if opts["max_steps"] is None else opts["max_steps"]
    if max_steps < 1:
        raise ValueError(f"eval.max_steps must be >= 1; got {max_steps}.")
    dropped = 0
    if opts["goals"] == "eval":
        tasks, dropped = _exclude_run_training_tasks(task_sampler, state["config"])
    elif task_sampler.train_tasks is None:
        raise ValueError("eval.goals=train needs a finite pool of training tasks; this run's task sampler draws "
                         "fresh tasks every meta-batch (set tasks.num_train_tasks, or use eval.goals=eval).")
    else:
        tasks = task_sampler.train_tasks.clone()

    init = str(opts["init"])
    if init == "run":
        w0 = state["algo"]["w"]
    elif init == "random":
        w0 = None
    else:
        _, other = load_run(init, trust_targets=trust_targets)
        w0 = other["algo"]["w"]

    env = env_factory(cfg.env)(num_tasks=len(tasks), seed=seed + 2)   # with env.transforms, as the run's
    env.set_task(tasks)
    source = TrajectorySampler(env, policy, backend=cfg.get("sampler_backend", "collector"))
    if cfg.get("exact", False):
        source = env.exact_model(cfg.gamma).oracle(policy, source)
    kwargs = {"episodes": opts["episodes"]} if opts["episodes"] is not None else {}
    evaluator = instantiate(cfg.evaluator, curve=True, **kwargs)(env=env, policy=policy, gamma=cfg.gamma, seed=seed)
    metrics = ("normalized_return", "sampled_return", "sampled_undiscounted_return")
    rows: dict[str, list[torch.Tensor]] = {}
    try:
        for r in range(opts["repeats"]):
            torch.manual_seed(seed + 1000 * r)
            load_w(algo, random_init(cfg, env, seed + 1 + r) if w0 is None else w0)
            entry = evaluator(algo, source, tasks, iteration=0, steps=max_steps, repeats=1)
            for m in metrics:
                if m in entry["curve"]:
                    rows.setdefault(m, []).append(torch.tensor(entry["curve"][m]))       # [k, N]
    finally:
        source.close()
    fields = flat_task_fields(tasks)
    result = {
        "run_dir": str(run_dir),
        "algo": algo.name,
        "evaluator": evaluator.name,
        "init": init,
        "goals_set": opts["goals"],
        "tasks": fields,
        "goals": next(iter(fields.values())),
        "K": K,
        "steps": list(range(max_steps + 1)),
        "repeats": opts["repeats"],
        "seed": seed,
        "overrides": list(overrides),
        "dropped_training_tasks": dropped,
    }
    if evaluator.name == "exact":
        result["optimal_return"] = evaluator.tabular.optimal_return(tasks).tolist()
    for m, curves in rows.items():
        result.update(_aggregate(torch.stack(curves), m))
    metric = "normalized_return" if "normalized_return" in rows else "sampled_undiscounted_return"
    out = Path(opts["out"]) if opts["out"] else Path(run_dir) / "eval"
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / f"{opts['name']}.json", result, indent=2)
    plot_adaptation_curves({f"{algo.name} from {init}": result}, out / f"{opts['name']}.png", K=K,
                           title=f"adaptation on {opts['goals']} tasks ({len(tasks)})", metric=metric)
    curve = result[f"{metric}_mean"]
    at_k = (f"{curve[K]:.3f} at k=K={K}, {curve[-1]:.3f} at k={max_steps}" if max_steps >= K else
            f"{curve[-1]:.3f} at k={max_steps} (eval.max_steps is below the K={K} steps of training)")
    log.info("adaptation curve of %s from %s: %s %.3f at k=0, %s; written to %s", run_dir, init, metric, curve[0],
             at_k, out / f"{opts['name']}.json")
    return result


def _trust_flags(argv: list[str]) -> tuple[list[str], list[str]]:
    """``--trust-target NAME`` / ``--trust-target=NAME`` (repeatable, anywhere) split off the other arguments."""
    rest, names, args = [], [], iter(argv)
    for arg in args:
        if arg == "--trust-target":
            name = next(args, None)
            if name is None:
                raise ValueError("--trust-target needs a module or target name, e.g. --trust-target mymodule.")
            names.append(name)
        elif arg.startswith("--trust-target="):
            names.append(arg.split("=", 1)[1])
        else:
            rest.append(arg)
    return rest, names


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else argv
    argv, trusted = _trust_flags(list(argv))
    if not argv or argv[0] in ("-h", "--help"):
        sys.stderr.write(__doc__.split("\n\n>>>")[0] + "\n")
        raise SystemExit(0 if argv else 2)
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    return evaluate_run(argv[0], argv[1:], trust_targets=trust_names(trusted, "--trust-target"))


def _interrupted(signum, frame) -> None:
    """SIGINT: stop at once with one line and 130. A ``KeyboardInterrupt`` would land inside a
    ``params.to_module(...)`` block, whose exit turns it into an unrelated ``RuntimeError`` traceback; the results
    are written atomically at the end, so nothing is left half-written."""
    sys.stdout.flush()
    sys.stderr.write("interrupted (SIGINT): the evaluation stopped before it finished\n")
    sys.stderr.flush()
    os._exit(130)


if __name__ == "__main__":
    import signal

    signal.signal(signal.SIGINT, _interrupted)
    try:
        main()
    except (UntrustedTarget, ValueError, FileNotFoundError, NonFiniteError) as err:   # CheckpointError: ValueError
        # refused input (a missing run, a bad override, a saved config naming untrusted code): one line, exit 2,
        # as train.py refuses; a non-finite evaluation exits 3, as a run that diverged
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        sys.stderr.write(f"error: {err}\n")
        sys.exit(EXIT_DIVERGED if isinstance(err, NonFiniteError) else EXIT_REFUSED)
