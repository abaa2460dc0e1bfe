"""MEMRL and the baselines on one preset's task family (``experiment=<preset>``), evaluated on its evaluation tasks.

    python experiments/presets.py --preset point_nav --workers 2       # 3 seeds x 5 algorithms (see --help)
    python experiments/presets.py --preset cheetah_vel --iterations 60 --workers 2
    python experiments/presets.py --preset cheetah_dir --quick --out /tmp/cd   # a smoke test (tiny sizes, < 1 min)

``experiments/point_nav.py`` is ``--preset point_nav``. What differs between presets (the title and the task noun
of the texts, the default ``--algos``, the ``--quick`` sizes, which targets are computed, the peers' budget) is in
``PRESETS`` below; a preset that is not listed there runs with generic texts and the locomotion targets.

Protocol:

1. Meta-training. For each seed and algorithm, ``python train.py experiment=<preset> algo=<a> seed=<s>`` (the
   preset's values for that algorithm come from its regime, ``conf/regime/<regime>/<a>.yaml``, and
   ``conf/per_algo/<preset>/``). Budgets are equal in
   sampled transitions: MEMRL's T meta-iterations (the preset's ``iterations``, or ``--iterations``) times the
   batches of B·D·H transitions one of its meta-iterations draws set the budget; an algorithm that draws c
   batches per meta-iteration (MEMRL and Reptile: K; MAML and FO-MAML: K + 1; multitask: 1; K is that
   algorithm's own ``inner.steps``, counted by running one meta-iteration) gets round(budget / c) iterations.
   Each run is evaluated about 5 times during training (the sampled evaluator's learning curve).
2. Evaluation. Every trained w is adapted by its own algorithm (its own inner solver, K and β: the proximal
   inner solve for MEMRL, plain policy-gradient steps for the others; multitask uses the preset's inner solver)
   on the task sampler's evaluation tasks and scored by the sampled evaluator after k = 0, 1, ..., KE inner steps
   (KE = ``--eval-steps``, default MEMRL's K), averaged over ``--repeats`` independent adaptations and the tasks.
   The evaluation tasks are held out (no training batch draws them) where the sampler holds tasks out
   (point_nav's goals, cheetah_vel's velocities); HalfCheetah-Dir's two directions leave nothing to hold out, so
   cheetah_dir is evaluated on its two training directions. Reference rows: a random initialisation of the same
   policy adapted with MEMRL's inner solver ("random init"), and, with ``--cross``, each baseline's w adapted
   with MEMRL's inner solver.
3. Aggregation over seeds. Each row at each k: the mean over seeds of each seed's mean over tasks and repeats,
   with a Student-t 95% confidence interval over seeds, for the undiscounted return Σ_h r_h (the number
   pytorch-maml-rl reports) and the discounted one; the learning curves (training-time evaluations, mean over
   seeds, against sampled transitions); and each algorithm's mean wall time per training run.

Writes ``<out>/<preset>.{json,md,png}`` (``point_nav_baselines.*`` for point_nav; ``--out``, default
``docs/results``; ``--quick`` writes ``<preset>_quick.*`` into ``--out`` or a fresh temporary folder).
Training runs live in ``outputs/experiments/<preset>[_quick]/<algo>_seed_<s>`` (their held-out evaluations in
``eval_<preset>/`` inside each run) and are reused when the script runs again.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, RUNS, _train_one, ci95, command, compact_json, compose, git_commit, machine, run_dir  # noqa: E402
from baselines import batches_per_iteration  # noqa: E402

ALGOS = ("memrl", "fomaml", "maml", "reptile", "multitask")
METRICS = ("sampled_undiscounted_return", "sampled_return")
WALL_TARGET_S = 300.0


@dataclass(frozen=True)
class Peers:
    """The peers' budget for one task family: B tasks x D trajectories x H steps per batch, ``batches`` batches per
    meta-iteration (MAML with one inner step: the inner batch and the validation batch), ``iterations``."""

    source: str
    B: int
    D: int
    H: int
    batches: int
    iterations: int
    meta_step: str
    tasks: str = "tasks"

    @property
    def transitions(self) -> int:
        return self.B * self.D * self.H * self.batches * self.iterations


@dataclass(frozen=True)
class Preset:
    """The facts of one preset the texts and the targets need (everything else is read from its config).

    ``tasks`` and ``tasks_short`` are format strings of the number of evaluation tasks ``n`` (the markdown's title
    and the figure's); ``task`` is the singular noun ("adaptation(s) per goal"). ``quick``: the ``--quick``
    overrides (keys the preset's config lacks are dropped). ``targets``: ``point_nav`` (a-c) or ``locomotion``
    (i-iii, the wall time and the budget against ``peers``).
    """

    title: str
    tasks: str = "{n} evaluation tasks"
    tasks_short: str = "{n} evaluation tasks"
    task: str = "task"
    algos: tuple[str, ...] = ("memrl", "fomaml", "reptile", "multitask")
    quick_algos: tuple[str, ...] = ("memrl", "fomaml", "multitask")
    quick: tuple[str, ...] = ("algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=10",
                              "tasks.num_eval_tasks=2", "evaluator.repeats=1", "evaluator.episodes=2")
    targets: str = "locomotion"
    peers: Peers | None = field(default=None)
    stem: str | None = None    # the outputs' file name (default: the preset's name)


# pytorch-maml-rl's configs/maml/halfcheetah-{vel,dir}.yaml: meta-batch-size 40, fast-batch-size 20,
# max_episode_steps 100, num-steps 1 (an inner batch and a validation batch per iteration), num-batches 500
_CHEETAH_PEERS = {"B": 40, "D": 20, "H": 100, "batches": 2, "iterations": 500, "meta_step": "TRPO (max KL 0.01)"}
PRESETS = {
    "point_nav": Preset(
        title="2-D navigation", tasks="{n} held-out goals", tasks_short="{n} held-out goals", task="goal",
        algos=ALGOS, quick_algos=("memrl", "fomaml"),
        quick=("algo.meta_batch_size=3", "env.num_trajectories=4", "env.horizon=10", "tasks.num_eval_tasks=3",
               "evaluator.repeats=1", "evaluator.episodes=4"),
        targets="point_nav",
        # point_nav.md is the peers' protocol page (experiments/peers_protocol.py); this comparison sits beside it
        stem="point_nav_baselines"),
    "cheetah_vel": Preset(
        title="HalfCheetah-Vel", tasks="{n} held-out target velocities", tasks_short="{n} held-out velocities",
        task="velocity",
        quick=("algo.meta_batch_size=3", "env.num_trajectories=2", "env.horizon=10", "tasks.num_eval_tasks=2",
               "evaluator.repeats=1", "evaluator.episodes=2"),
        peers=Peers("pytorch-maml-rl's HalfCheetahVel (configs/maml/halfcheetah-vel.yaml)", **_CHEETAH_PEERS)),
    "cheetah_dir": Preset(
        title="HalfCheetah-Dir",
        tasks="its {n} directions (the training tasks: two directions leave nothing to hold out)",
        tasks_short="{n} directions (the training tasks)", task="direction",
        # two tasks: B <= 2; the direction sampler's num_eval_tasks is not in the preset (all = both directions)
        quick=("algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=10", "evaluator.repeats=1",
               "evaluator.episodes=2"),
        peers=Peers("pytorch-maml-rl's HalfCheetahDir (configs/maml/halfcheetah-dir.yaml)", **_CHEETAH_PEERS,
                    tasks="tasks (draws of the two directions)")),
}
# batches per meta-iteration depend on the algorithm and its K only: count them on a tiny copy of the config
COUNT_SIZES = ["algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=4", "tasks.num_eval_tasks=1",
               "evaluator.repeats=1", "evaluator.episodes=4"]


def facts(preset: str) -> Preset:
    return PRESETS.get(preset) or Preset(title=preset)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="point_nav",
                   help=f"conf/experiment/<preset>.yaml (listed here: {', '.join(PRESETS)}; default point_nav)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=None,
                   help="default: the preset's (point_nav: all five; the others: memrl fomaml reptile multitask, "
                        "second-order MAML being slow on a simulator; --quick: point_nav memrl fomaml, the others "
                        "memrl fomaml multitask)")
    p.add_argument("--iterations", type=int, default=None,
                   help="MEMRL's meta-iterations T, which set the budget (default: the preset's; --quick: 2)")
    p.add_argument("--eval-steps", type=int, default=None, help="KE, the last inner step scored (default: MEMRL's K)")
    p.add_argument("--repeats", type=int, default=None,
                   help="adaptations per evaluation task (default: the preset's evaluator.repeats; --quick: 1)")
    p.add_argument("--cross", action=argparse.BooleanOptionalAction, default=True,
                   help="also adapt each baseline's w with MEMRL's inner solver")
    p.add_argument("--workers", type=int, default=1, help="training runs in parallel (one process each)")
    p.add_argument("--fresh", action="store_true", help="retrain (and re-evaluate) every run")
    p.add_argument("--out", type=Path, default=None, help="where the results go (default docs/results)")
    p.add_argument("--quick", action="store_true", help="1 seed, two or three algorithms, tiny sizes (a smoke test)")
    args = p.parse_args(argv)
    if not (ROOT / "conf" / "experiment" / f"{args.preset}.yaml").exists():
        options = sorted(f.stem for f in (ROOT / "conf" / "experiment").glob("*.yaml"))
        p.error(f"--preset {args.preset}: no conf/experiment/{args.preset}.yaml; options: {', '.join(options)}")
    preset = facts(args.preset)
    if args.quick:
        args.seeds = args.seeds[:1]
        args.algos = args.algos or list(preset.quick_algos)
        args.iterations = args.iterations or 2
        args.repeats = args.repeats or 1
        args.out = args.out or Path(tempfile.mkdtemp(prefix=f"{args.preset}_quick_"))
    args.algos = args.algos or list(preset.algos)
    args.out = args.out or ROOT / "docs" / "results"
    return args


def base_overrides(preset: str, algo: str, extra: list[str]) -> list[str]:
    return [f"experiment={preset}", f"algo={algo}", "progress=false", "logger=csv", *extra]


_ABSENT = object()


def accepted(preset: str, overrides: list[str] | tuple[str, ...]) -> list[str]:
    """The ``key=value`` overrides whose key the preset's config has (a task sampler without ``num_eval_tasks``
    in its config, as the direction sampler's, would refuse ``tasks.num_eval_tasks=...``)."""
    from omegaconf import OmegaConf

    cfg = compose([f"experiment={preset}", "algo=memrl"])
    return [o for o in overrides if OmegaConf.select(cfg, o.split("=", 1)[0], default=_ABSENT) is not _ABSENT]


def settings_of(cfg) -> dict:
    """The composed values that define one algorithm's run (read from the config, never assumed)."""
    algo, inner, env = cfg.algo, cfg.inner, cfg.env
    opt = algo.get("meta_optimizer")
    return {
        "algo": str(algo._target_).rsplit(".", 1)[-1],
        "K": int(inner.steps), "beta": float(inner.beta),
        "inner_optimizer": None if inner.get("optimizer") is None else str(inner.optimizer._target_),
        **{name: float(algo[name]) for name in ("lam", "alpha", "epsilon") if name in algo},
        "B": int(algo.meta_batch_size), "D": int(env.num_trajectories), "H": int(env.horizon),
        "baseline": str(cfg.estimator.baseline), "normalize_advantages": bool(cfg.estimator.normalize_advantages),
        "weights": str(cfg.estimator.weights),
        "meta_optimizer": None if opt is None else str(opt._target_),
        "gamma": float(cfg.gamma), "num_eval_tasks": cfg.tasks.get("num_eval_tasks"),
    }


def plan(preset: str, algos: list[str], extra: list[str], T: int | None) -> tuple[int, dict[str, dict]]:
    """MEMRL's T and, per algorithm, its settings, batches per iteration, iterations and sampled transitions."""
    memrl_cfg = compose(base_overrides(preset, "memrl", extra))
    if T is None:     # the preset's iterations, or those its budget of transitions gives MEMRL
        from memrl_trl.build import apply_transition_budget

        T = int(apply_transition_budget(memrl_cfg).iterations)
    sizes = accepted(preset, COUNT_SIZES)
    cost = {a: batches_per_iteration([*base_overrides(preset, a, extra), *sizes]) for a in {"memrl", *algos}}
    budget = T * cost["memrl"]
    out = {}
    for a in algos:
        settings = settings_of(compose(base_overrides(preset, a, extra)))
        n = max(1, round(budget / cost[a]))
        per_batch = settings["B"] * settings["D"] * settings["H"]
        settings.update(iterations=n, batches_per_iteration=cost[a], transitions=n * cost[a] * per_batch,
                        eval_interval=max(1, n // 5))
        out[a] = settings
    return T, out


# keys that may differ between a cached run and the job without making the run another experiment: a run
# trained for fewer iterations is continued from its checkpoint (as _common.run_trainings does); on_nonfinite only
# acts on a run that diverged, which then has no result to reuse; trust_targets only says what a resume may read
RESUMABLE = {"iterations", "eval_interval", "checkpoint_interval", "progress", "resume", "on_nonfinite",
             "trust_targets"}


def changed_settings(out: Path, overrides: list[str]) -> list[str]:
    """Top-level config keys whose values differ between the run in ``out`` (its checkpoint) and ``overrides``.

    The preset is tuned while results are made: a cached run of older values must be retrained, not reused.
    """
    from omegaconf import OmegaConf

    from memrl_trl.checkpoint import load_checkpoint
    from memrl_trl.trust import check_saved_config, config_targets, trust_names

    ckpt = out / "checkpoints" / "last.pt"
    if not ckpt.exists():
        return []
    saved = load_checkpoint(ckpt).get("config", {})
    job = compose(overrides)
    # nothing here builds the saved config, but a cached run that names code the job does not is not one this
    # script wrote: stop and say so rather than retrain over it (resume would refuse it the same way)
    check_saved_config(saved, str(ckpt), trust=trust_names(job.get("trust_targets")), chosen=config_targets(job))
    now = OmegaConf.to_container(job, resolve=True)
    return sorted(k for k in set(saved) | set(now) if k not in RESUMABLE and saved.get(k) != now.get(k))


def train_runs(name: str, jobs: dict[str, list[str]], workers: int, fresh: bool) -> dict[str, dict]:
    """``_common.run_trainings``' caching and worker pool (``tag -> summary``), for runs with any evaluator.

    As ``run_trainings``, except that its progress line prints the run's own headline metric (the sampled
    evaluator has no normalized return), and that a cached run whose settings differ from the job's (beyond
    the number of iterations) is trained again from scratch.
    """
    import multiprocessing as mp
    import shutil
    from concurrent.futures import ProcessPoolExecutor

    summaries, todo = {}, []
    for tag, overrides in jobs.items():
        out = run_dir(name, tag)
        changed = changed_settings(out, overrides) if out.exists() and not fresh else []
        if changed:
            print(f"  {tag}: settings changed since it was trained ({', '.join(changed)}); training it again")
        if (fresh or changed) and out.exists():
            shutil.rmtree(out)
        summary_file = out / "summary.json"
        if summary_file.exists():
            summary = json.loads(summary_file.read_text())
            if summary["iterations"] == int(compose(overrides).iterations):
                summaries[tag] = summary
                continue
        todo.append((tag, overrides, str(out)))
    if not todo:
        return summaries
    print(f"[{name}] training {len(todo)} run(s) with {workers} worker(s) ({len(summaries)} cached in "
          f"{RUNS / name})", flush=True)
    t0 = time.perf_counter()
    args = [(overrides, out) for _, overrides, out in todo]
    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for (tag, _, _), summary in zip(todo, pool.map(_train_one, args)):
                summaries[tag] = _report(tag, summary)
    else:
        for (tag, _, _), a in zip(todo, args):
            summaries[tag] = _report(tag, _train_one(a))
    print(f"[{name}] done in {time.perf_counter() - t0:.0f} s", flush=True)
    return {tag: summaries[tag] for tag in jobs}


def _report(tag: str, summary: dict) -> dict:
    metric = summary["headline_metric"]
    print(f"  {tag}: {metric} {summary[metric]:.3f} ({summary['wall_time_s']:.0f} s)", flush=True)
    return summary


def evaluate(run: Path, folder: str, name: str, max_steps: int, repeats: int, init: str = "run") -> dict:
    """``evaluate_run`` on the evaluation tasks, cached in ``run/<folder>/<name>.json`` while it is newer than
    the checkpoints it read and has the requested k and repeats."""
    from memrl_trl.evaluate import evaluate_run

    out = run / folder
    cached = out / f"{name}.json"
    sources = [run / "checkpoints" / "last.pt"] + ([Path(init) / "checkpoints" / "last.pt"]
                                                   if init not in ("run", "random") else [])
    if cached.exists() and all(cached.stat().st_mtime > s.stat().st_mtime for s in sources):
        result = json.loads(cached.read_text())
        if len(result["steps"]) == max_steps + 1 and result["repeats"] == repeats:
            return result
    return evaluate_run(run, ["eval.evaluator=sampled", f"eval.max_steps={max_steps}", f"eval.repeats={repeats}",
                              f"eval.init={init}", f"eval.out={out}", f"eval.name={name}"])


def aggregate(per_seed: list[dict]) -> dict:
    """Mean and 95% CI over seeds (Student t, unclipped) at each k, of each seed's mean over tasks and repeats."""
    row = {"steps": per_seed[0]["steps"]}
    ks = range(len(row["steps"]))
    for m in METRICS:
        curves = [r[f"{m}_mean"] for r in per_seed]                             # [seeds][k]
        cis = [ci95([c[k] for c in curves], low=-math.inf, high=math.inf) for k in ks]
        row[f"{m}_mean"] = [statistics.fmean(c[k] for c in curves) for k in ks]
        row[f"{m}_ci95"] = [[lo for lo, _ in cis], [hi for _, hi in cis]]
        row[f"{m}_per_seed"] = curves
        row[f"{m}_per_seed_per_goal"] = [r[f"{m}_per_goal"] for r in per_seed]    # [seeds][goals][k]
        row[f"{m}_per_seed_ci95_over_repeats"] = [r[f"{m}_ci95_over_repeats"] for r in per_seed]
    return row


def learning_curve(run: Path, cost: int, per_batch: int) -> dict:
    """The training-time evaluations (sampled evaluator): undiscounted returns of w and θ̃ against transitions."""
    history = json.loads((run / "eval_history.json").read_text())
    return {"iteration": [e["iteration"] for e in history],
            "transitions": [e["iteration"] * cost * per_batch for e in history],
            "undiscounted_meta_return": [e["mean"]["sampled_undiscounted_meta_return"] for e in history],
            "undiscounted_adapted_return": [e["mean"]["sampled_undiscounted_adapted_return"] for e in history]}


def mean_learning_curve(per_seed: list[dict]) -> dict:
    """The seeds' learning curves averaged at the iterations every seed evaluated."""
    its = sorted(set.intersection(*(set(c["iteration"]) for c in per_seed)))
    out = {"iteration": its, "transitions": []}
    for key in ("undiscounted_meta_return", "undiscounted_adapted_return"):
        out[key] = [statistics.fmean(c[key][c["iteration"].index(t)] for c in per_seed) for t in its]
    first = per_seed[0]
    out["transitions"] = [first["transitions"][first["iteration"].index(t)] for t in its]
    return out


def _cell(row: dict, metric: str, k: int, n_seeds: int) -> str:
    m = row[f"{metric}_mean"][k]
    if n_seeds < 2:
        return f"{m:.2f}"
    lo, hi = row[f"{metric}_ci95"][0][k], row[f"{metric}_ci95"][1][k]
    return f"{m:.2f} [{lo:.2f}, {hi:.2f}]"


def _seconds(s: float | None) -> str:
    return "–" if s is None else f"{s:.0f} s" if s >= 10 else f"{s:.1f} s"


def _at(row: dict, k: int, metric: str = "sampled_undiscounted_return") -> tuple[float, float, float]:
    return row[f"{metric}_mean"][k], row[f"{metric}_ci95"][0][k], row[f"{metric}_ci95"][1][k]


def targets(rows: dict, own: dict[str, str], k: int, wall: dict[str, float], n_seeds: int) -> list[dict]:
    """point_nav's target lines: each has a key, met (bool or None when it cannot be computed) and its text."""
    lines = []
    fmt = "{:.2f} [{:.2f}, {:.2f}]".format
    memrl = rows.get(own.get("memrl"))
    others = {a: rows[label] for a, label in own.items() if a != "memrl"}
    if memrl is None or not others:
        lines.append({"key": "a_memrl_ge_best_baseline", "met": None,
                      "text": "(a) not computed: it needs MEMRL and at least one baseline."})
    else:
        best = max(others, key=lambda a: _at(others[a], k)[0])
        (m, lo, hi), (bm, blo, bhi) = _at(memrl, k), _at(others[best], k)
        overlap = "the CIs overlap" if lo <= bhi and blo <= hi else "the CIs do not overlap"
        lines.append({"key": "a_memrl_ge_best_baseline", "met": m >= bm,
                      "text": f"(a) MEMRL at k={k} ≥ the best baseline ({best}) at k={k}: "
                              f"{'met' if m >= bm else 'missed'}: {fmt(m, lo, hi)} vs {fmt(bm, blo, bhi)}; "
                              f"{overlap if n_seeds > 1 else 'no CIs with 1 seed'}."})
    if memrl is not None:
        refs = [("b_memrl_clearly_above_its_k0", "its own k=0", memrl, 0)]
        if "random init" in rows:
            refs.append(("b_memrl_clearly_above_random_init", f"the random init at k={k}", rows["random init"], k))
        m, lo, hi = _at(memrl, k)
        for key, what, ref, k_ref in refs:
            rm, rlo, rhi = _at(ref, k_ref)
            # "clearly": MEMRL's CI lies above the other's; one seed has no CI, so nothing is decided
            met = lo > rhi if n_seeds > 1 else None
            verdict = {True: "met", False: "missed", None: "not decided (1 seed: no CI)"}[met]
            lines.append({"key": key, "met": met,
                          "text": f"(b) MEMRL at k={k} clearly above {what} (its CI's low end above the other's "
                                  f"high end): {verdict}: {fmt(m, lo, hi)} vs {fmt(rm, rlo, rhi)}."})
    mean_wall = statistics.fmean(wall.values())
    lines.append({"key": "c_wall_time_per_run_le_300s", "met": mean_wall <= WALL_TARGET_S,
                  "text": f"(c) mean wall time of a training run ≤ {WALL_TARGET_S:.0f} s: "
                          f"{'met' if mean_wall <= WALL_TARGET_S else 'missed'}: {_seconds(mean_wall)} over all runs ("
                          + ", ".join(f"{a} {_seconds(s)}" for a, s in wall.items()) + ")."})
    return lines


def locomotion_targets(rows: dict, own: dict[str, str], k: int, n_seeds: int) -> list[dict]:
    """The simulator presets' targets, on the undiscounted return at k = K (MEMRL's own K):

    (i) MEMRL above its own k = 0; (ii) above the multitask policy adapted its own way; (iii) above the random
    init adapted by MEMRL's solver. Met: MEMRL's mean is the larger; each line also says whether the 95% CIs over
    seeds overlap ("clearly above": MEMRL's CI's low end above the other's high end).
    """
    fmt = "{:.2f} [{:.2f}, {:.2f}]".format
    memrl = rows.get(own.get("memrl"))
    refs = [("i_memrl_above_its_k0", "(i)", "its own k=0 (before adaptation)", "memrl", 0),
            ("ii_memrl_above_multitask", "(ii)", f"the multitask policy (own adaptation) at k={k}", "multitask", k),
            ("iii_memrl_above_random_init", "(iii)", f"the random init (MEMRL's adaptation) at k={k}", "random", k)]
    lines = []
    for key, tag, what, needs, k_ref in refs:
        ref = {"memrl": memrl, "multitask": rows.get(own.get("multitask")), "random": rows.get("random init")}[needs]
        if memrl is None or ref is None:
            lacking = "MEMRL" if memrl is None else {"multitask": "multitask (add it to --algos)",
                                                     "random": "the random init row"}[needs]
            lines.append({"key": key, "met": None, "clearly": None,
                          "text": f"{tag} MEMRL at k={k} above {what}: not computed: it needs {lacking}."})
            continue
        (m, lo, hi), (rm, rlo, rhi) = _at(memrl, k), _at(ref, k_ref)
        met = m > rm
        clearly = lo > rhi if n_seeds > 1 else None
        if clearly is None:
            how = "1 seed: no CIs"
        elif lo <= rhi and rlo <= hi:
            how = "the CIs overlap (not clearly)"
        else:
            how = "the CIs do not overlap (" + ("clearly above" if clearly else "clearly below") + ")"
        both = (f"{fmt(m, lo, hi)} vs {fmt(rm, rlo, rhi)}" if n_seeds > 1 else f"{m:.2f} vs {rm:.2f}")
        lines.append({"key": key, "met": met, "clearly": clearly,
                      "text": f"{tag} MEMRL at k={k} above {what}: {'met' if met else 'missed'}: {both}; {how}."})
    return lines


def wall_line(wall: dict[str, float]) -> str:
    return (f"Wall time (no target): a training run took {_seconds(statistics.fmean(wall.values()))} on average over "
            "all runs (" + ", ".join(f"{a} {_seconds(s)}" for a, s in wall.items()) + "), on the machine above.")


def budget_line(settings: dict[str, dict], peers: Peers | None) -> dict:
    """How far the runs' sampled transitions are from the peers' budget (one line of text, and its numbers)."""
    memrl = settings.get("memrl") or next(iter(settings.values()))
    ns = [c["transitions"] for c in settings.values()]
    mine = (f"{ns[0]:,}" if min(ns) == max(ns) else f"{min(ns):,} to {max(ns):,}")
    per_batch = memrl["B"] * memrl["D"] * memrl["H"]
    how = (f"MEMRL: T = {memrl['iterations']} meta-iterations × {memrl['batches_per_iteration']} batches of "
           f"{memrl['B']} × {memrl['D']} × {memrl['H']} = {per_batch:,} transitions")
    if peers is None:
        return {"transitions": ns, "peers": None,
                "text": f"Budget: each run sampled {mine} transitions ({how}); no peers' budget is listed for this "
                        "preset."}
    ratio = peers.transitions / max(ns)
    peer_batch = peers.B * peers.D * peers.H
    meta = str(memrl["meta_optimizer"]).rsplit(".", 1)[-1] if memrl["meta_optimizer"] else "plain gradient"
    return {"transitions": ns, "peers": peers.transitions, "fraction_of_peers": max(ns) / peers.transitions,
            "text": f"Budget (how far these reduced runs are from the peers'): each run sampled {mine} transitions "
                    f"({how}), {100 * max(ns) / peers.transitions:.3g}% of the {peers.transitions:,} of "
                    f"{peers.source}: {peers.B} {peers.tasks} × {peers.D} trajectories × H = {peers.H} = "
                    f"{peer_batch:,} transitions per batch ({_times(peer_batch / per_batch)}× these runs'), "
                    f"{peers.batches} batches per iteration, {peers.iterations} iterations, {peers.meta_step} "
                    f"meta-steps where these runs use {meta}; the peers sample {_times(ratio)}× these runs' budget."}


def _times(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 else f"{x:.3g}"


def markdown(data: dict, stem: str) -> str:
    preset = facts(data.get("preset", "point_nav"))
    KE, K, n = data["eval_steps"], data["K"], len(data["seeds"])
    band = "mean [95% CI over seeds, Student t]" if n > 1 else "mean (1 seed: no CI)"
    ks = [f"k={k}" + (" = K" if k == K else "") for k in range(1, KE + 1)]
    header = "| method | k=0 (before adaptation) | " + " | ".join(ks) + " | wall time per run |"
    rule = "|" + "---|" * (KE + 3)
    s = data["settings"]
    lines = [f"### {preset.title}: MEMRL and the baselines on {preset.tasks.format(n=data['num_goals'])}", "",
             f"Regenerate: `{data['command']}`  ", f"Commit: {data['commit']}  ", f"Machine: {data['machine']}", "",
             "| algo | K | β | λ / α / ε | B × D × H | baseline | normalized adv. | meta-optimizer | iterations | "
             "sampled transitions |", "|" + "---|" * 10]
    for a, c in s.items():
        steps = " / ".join(f"{c[x]:g}" if x in c else "–" for x in ("lam", "alpha", "epsilon"))
        lines.append(f"| {a} | {c['K']} | {c['beta']:g} | {steps} | {c['B']} × {c['D']} × {c['H']} | {c['baseline']} "
                     f"| {c['normalize_advantages']} | {c['meta_optimizer']} | {c['iterations']} | "
                     f"{c['transitions']:,} |")
    for metric, what in (("sampled_undiscounted_return", "Undiscounted return Σ_h r_h"),
                         ("sampled_return", f"Discounted return (γ = {data['gamma']:g})")):
        lines += ["", f"{what} after k inner steps, {band}, {n} seed(s), {data['repeats']} adaptation(s) per "
                      f"{preset.task}:", "", header, rule]
        for label, row in data["rows"].items():
            wall = data["wall_time_s"].get(row["algo"]) if row["kind"] == "own" else None
            cells = [_cell(row, metric, k, n) for k in range(KE + 1)]
            lines.append(f"| {label} | " + " | ".join(cells) + f" | {_seconds(wall)} |")
    lines += ["", f"Targets (undiscounted return, k = {data['target_k']}):", ""]
    lines += [f"- {t['text']}" for t in data["targets"]]
    if preset.targets != "point_nav":
        lines += ["", data["wall_time_line"], "", data["budget"]["text"], "", *learning_table(data)]
    lines += ["", f"![{stem}]({stem}.png)"]
    return "\n".join(lines) + "\n"


def learning_table(data: dict) -> list[str]:
    """The learning curves as a table: per algorithm and evaluated meta-iteration t, the training-time evaluation
    (undiscounted return of the adapted θ̃ and of the meta-policy w, mean over seeds)."""
    lines = [f"Learning curves: the training-time evaluations (the sampled evaluator on the same tasks, each method "
             f"adapted its own way), undiscounted return, mean over {len(data['seeds'])} seed(s):", "",
             "| algo | meta-iteration t | sampled transitions | adapted θ̃ | meta-policy w |", "|" + "---|" * 5]
    for a, c in data["learning_curves_mean"].items():
        for t, x, ad, me in zip(c["iteration"], c["transitions"], c["undiscounted_adapted_return"],
                                c["undiscounted_meta_return"]):
            lines.append(f"| {a} | {t} | {x:,} | {ad:.2f} | {me:.2f} |")
    return lines


def evaluate_rows(preset: str, name: str, algos: list[str], seeds: list[int], KE: int, repeats: int,
                  cross: bool) -> dict:
    """Every row of the tables: ``label -> {"kind", "algo", "per_seed"}`` (one ``evaluate_run`` result per seed).

    Rows: each algorithm's w adapted its own way ("own"); with MEMRL trained, a random init adapted by MEMRL's
    solver ("random") and, with ``cross``, each baseline's w adapted by MEMRL's solver ("cross").
    """
    folder = f"eval_{preset}"
    rows = {}
    for a in algos:
        rows[f"{a} (own adaptation)"] = {"kind": "own", "algo": a, "per_seed": [
            evaluate(run_dir(name, f"{a}_seed_{s}"), folder, "held_out", KE, repeats) for s in seeds]}
    if "memrl" not in algos:
        return rows
    memrl = [run_dir(name, f"memrl_seed_{s}") for s in seeds]
    rows["random init"] = {"kind": "random", "algo": None, "per_seed": [
        evaluate(r, folder, "held_out_random", KE, repeats, "random") for r in memrl]}
    for a in (a for a in algos if cross and a != "memrl"):
        rows[f"{a} w, MEMRL's adaptation"] = {"kind": "cross", "algo": a, "per_seed": [
            evaluate(r, folder, f"held_out_{a}_w", KE, repeats, str(run_dir(name, f"{a}_seed_{s}")))
            for r, s in zip(memrl, seeds)]}
    return rows


def main(argv=None) -> dict:
    args = parse_args(argv)
    preset = facts(args.preset)
    name = args.preset + ("_quick" if args.quick else "")
    extra = accepted(args.preset, preset.quick) if args.quick else []
    memrl_cfg = compose(base_overrides(args.preset, "memrl", extra))
    K = int(memrl_cfg.inner.steps)
    KE = K if args.eval_steps is None else args.eval_steps
    repeats = int(memrl_cfg.evaluator.get("repeats", 3)) if args.repeats is None else args.repeats
    T, settings = plan(args.preset, args.algos, extra, args.iterations)
    jobs = {f"{a}_seed_{s}": [*base_overrides(args.preset, a, extra), "transitions=null",
                              f"iterations={c['iterations']}",
                              f"eval_interval={c['eval_interval']}", f"checkpoint_interval={c['eval_interval']}",
                              f"seed={s}"]
            for a, c in settings.items() for s in args.seeds}
    summaries = train_runs(name, jobs, args.workers, args.fresh)

    evaluated = evaluate_rows(args.preset, name, args.algos, args.seeds, KE, repeats, args.cross)
    rows = {label: {"kind": r["kind"], "algo": r["algo"], "adapted_by": r["per_seed"][0]["algo"],
                    **aggregate(r["per_seed"])} for label, r in evaluated.items()}
    own = {r["algo"]: label for label, r in rows.items() if r["kind"] == "own"}
    wall_per_seed = {a: [summaries[f"{a}_seed_{s}"]["wall_time_s"] for s in args.seeds] for a in args.algos}
    wall = {a: statistics.fmean(w) for a, w in wall_per_seed.items()}
    first = next(iter(evaluated.values()))["per_seed"][0]
    goals = first["goals"]
    curves = {a: [learning_curve(run_dir(name, f"{a}_seed_{s}"), c["batches_per_iteration"],
                                 c["B"] * c["D"] * c["H"]) for s in args.seeds]
              for a, c in settings.items()}
    data = {
        "command": command(), "commit": git_commit(), "machine": machine(), "preset": args.preset,
        "quick": args.quick, "seeds": args.seeds, "algos": args.algos, "iterations_memrl": T, "K": K,
        "eval_steps": KE, "repeats": repeats, "target_k": min(K, KE), "gamma": float(memrl_cfg.gamma),
        "num_goals": len(goals), "goals": goals, "tasks": first.get("tasks"), "settings": settings,
        "overrides": jobs, "wall_time_s": wall, "wall_time_s_per_seed": wall_per_seed,
        "learning_curves": curves,
        "learning_curves_mean": {a: mean_learning_curve(c) for a, c in curves.items()},
        "rows": rows,
    }
    if preset.targets == "point_nav":
        data["targets"] = targets(rows, own, data["target_k"], wall, len(args.seeds))
    else:
        data["targets"] = locomotion_targets(rows, own, data["target_k"], len(args.seeds))
        data["wall_time_line"] = wall_line(wall)
        data["budget"] = budget_line(settings, preset.peers)
    write_outputs(data, args.out, (preset.stem or args.preset) + ("_quick" if args.quick else ""))
    return data


def plot(data: dict, path: Path) -> None:
    """Two panels: the undiscounted return against the inner step k per row (each method adapted its own way
    and the random init; the cross rows are in the tables), and the learning curves over training (the
    training-time evaluations: adapted θ̃ solid, meta-policy w dashed, mean over seeds, against sampled
    transitions)."""
    import matplotlib
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    preset, n = facts(data.get("preset", "point_nav")), len(data["seeds"])
    metric = "sampled_undiscounted_return"
    fig = Figure(figsize=(13, 4.6))
    ax_k, ax_t = fig.subplots(1, 2)
    rows = {label: r for label, r in data["rows"].items() if r["kind"] != "cross"}
    for i, (label, r) in enumerate(rows.items()):
        c = colors[i % len(colors)]
        ax_k.plot(r["steps"], r[f"{metric}_mean"], "-o", ms=3, color=c, label=label)
        ax_k.fill_between(r["steps"], r[f"{metric}_ci95"][0], r[f"{metric}_ci95"][1], color=c, alpha=0.2, lw=0)
    ax_k.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax_k.axvline(data["K"], color="k", ls=":", lw=1, label=f"K = {data['K']} (training)")
    ax_k.set(xlabel="inner steps k", ylabel="sampled undiscounted return (mean over tasks)",
             title=f"{preset.tasks_short.format(n=data['num_goals'])}, {n} seed(s)"
                   + (", band: 95% CI" if n > 1 else ""))
    ax_k.grid(True, lw=0.3)
    ax_k.legend(fontsize=8)
    labels = [label for label in rows if rows[label]["kind"] == "own"]
    for i, label in enumerate(labels):
        a = rows[label]["algo"]
        curve = data["learning_curves_mean"][a]
        c = colors[i % len(colors)]
        ax_t.plot(curve["transitions"], curve["undiscounted_adapted_return"], "-o", ms=3, color=c,
                  label=f"{a}: adapted θ̃")
        ax_t.plot(curve["transitions"], curve["undiscounted_meta_return"], "--", lw=1, color=c,
                  label=f"{a}: meta-policy w")
    ax_t.set(xlabel="sampled transitions (training)", ylabel="sampled undiscounted return (mean over tasks)",
             title=f"training-time evaluations, mean over {n} seed(s)")
    ax_t.grid(True, lw=0.3)
    ax_t.legend(fontsize=7, ncol=2)
    fig.suptitle(f"{preset.title}: MEMRL and the baselines")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def write_outputs(data: dict, out: Path, stem: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    plot(data, out / f"{stem}.png")
    (out / f"{stem}.json").write_text(compact_json(data) + "\n")
    text = markdown(data, stem)
    (out / f"{stem}.md").write_text(text)
    print(text)
    print(f"wrote {out / stem}.json, .md and .png", flush=True)


if __name__ == "__main__":
    main()
