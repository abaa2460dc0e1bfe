"""MEMRL and the baselines on MAML's 2-D navigation (``experiment=point_nav``), evaluated on held-out goals.

    python experiments/point_nav.py --workers 2          # 3 seeds x 5 algorithms (see --help)
    python experiments/point_nav.py --quick --out /tmp/pn  # a smoke test of the script (tiny sizes, < 1 min)

Protocol:

1. Meta-training. For each seed and algorithm, ``python train.py experiment=point_nav algo=<a> seed=<s>``
   (the preset's values for that algorithm come from ``conf/per_algo/point_nav/<a>.yaml``). Budgets are equal
   in sampled transitions: MEMRL's T meta-iterations (the preset's ``iterations``, or ``--iterations``) times
   the batches of B·D·H transitions one of its meta-iterations draws set the budget; an algorithm that draws
   c batches per meta-iteration (MEMRL and Reptile: K; MAML and FO-MAML: K + 1; multitask: 1; K is that
   algorithm's own ``inner.steps``, counted by running one meta-iteration) gets round(budget / c) iterations.
   Each run is evaluated about 5 times during training (the sampled evaluator's learning curve).
2. Held-out evaluation. Every trained w is adapted by its own algorithm (its own inner solver, K and β: the
   proximal inner solve for MEMRL, plain policy-gradient steps for the others; multitask uses the preset's
   inner solver) on the task sampler's evaluation goals, which no training batch draws, and scored by the
   sampled evaluator after k = 0, 1, ..., KE inner steps (KE = ``--eval-steps``, default MEMRL's K), averaged
   over ``--repeats`` independent adaptations and the goals. Reference rows: a random initialisation of the
   same policy adapted with MEMRL's inner solver ("random init"), and, with ``--cross``, each baseline's w
   adapted with MEMRL's inner solver.
3. Aggregation over seeds. Each row at each k: the mean over seeds of each seed's mean over goals and repeats,
   with a Student-t 95% confidence interval over seeds, for the undiscounted return Σ_h r_h (the number
   pytorch-maml-rl reports) and the discounted one; and each algorithm's mean wall time per training run.

Writes ``<out>/point_nav.{json,md,png}`` (``--out``, default ``docs/results``; ``--quick`` writes
``point_nav_quick.*`` into ``--out`` or a fresh temporary folder). Training runs and their evaluations live in
``outputs/experiments/point_nav[_quick]/<algo>_seed_<s>`` and are reused when the script runs again.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, RUNS, _train_one, ci95, command, compose, git_commit, machine, run_dir  # noqa: E402
from baselines import batches_per_iteration  # noqa: E402

ALGOS = ("memrl", "fomaml", "maml", "reptile", "multitask")
QUICK = ["algo.meta_batch_size=3", "env.num_trajectories=4", "env.horizon=10", "tasks.num_eval_tasks=3",
         "evaluator.repeats=1", "evaluator.episodes=4"]
# batches per meta-iteration depend on the algorithm and its K only: count them on a tiny copy of the config
COUNT_SIZES = ["algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=4", "tasks.num_eval_tasks=1",
               "evaluator.repeats=1", "evaluator.episodes=4"]
METRICS = ("sampled_undiscounted_return", "sampled_return")
WALL_TARGET_S = 300.0


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--algos", nargs="+", choices=ALGOS, default=None,
                   help=f"default: {' '.join(ALGOS)} (--quick: memrl fomaml)")
    p.add_argument("--iterations", type=int, default=None,
                   help="MEMRL's meta-iterations T, which set the budget (default: the preset's; --quick: 2)")
    p.add_argument("--eval-steps", type=int, default=None, help="KE, the last inner step scored (default: MEMRL's K)")
    p.add_argument("--repeats", type=int, default=None, help="adaptations per goal (default 3; --quick: 1)")
    p.add_argument("--cross", action=argparse.BooleanOptionalAction, default=True,
                   help="also adapt each baseline's w with MEMRL's inner solver")
    p.add_argument("--workers", type=int, default=1, help="training runs in parallel (one process each)")
    p.add_argument("--fresh", action="store_true", help="retrain (and re-evaluate) every run")
    p.add_argument("--out", type=Path, default=None, help="where the results go (default docs/results)")
    p.add_argument("--quick", action="store_true", help="1 seed, memrl and fomaml, tiny sizes (a smoke test)")
    args = p.parse_args(argv)
    if args.quick:
        args.seeds = args.seeds[:1]
        args.algos = args.algos or ["memrl", "fomaml"]
        args.iterations = args.iterations or 2
        args.repeats = args.repeats or 1
        args.out = args.out or Path(tempfile.mkdtemp(prefix="point_nav_quick_"))
    args.algos = args.algos or list(ALGOS)
    args.repeats = args.repeats or 3
    args.out = args.out or ROOT / "docs" / "results"
    return args


def base_overrides(algo: str, extra: list[str]) -> list[str]:
    return ["experiment=point_nav", f"algo={algo}", "progress=false", "logger=csv", *extra]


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
        "baseline": str(algo.baseline), "normalize_advantages": bool(algo.get("normalize_advantages", False)),
        "meta_optimizer": None if opt is None else str(opt._target_),
        "gamma": float(cfg.gamma), "num_eval_tasks": cfg.tasks.get("num_eval_tasks"),
    }


def plan(algos: list[str], extra: list[str], T: int | None) -> tuple[int, dict[str, dict]]:
    """MEMRL's T and, per algorithm, its settings, batches per iteration, iterations and sampled transitions."""
    memrl_cfg = compose(base_overrides("memrl", extra))
    T = int(memrl_cfg.iterations) if T is None else int(T)
    cost = {a: batches_per_iteration([*base_overrides(a, extra), *COUNT_SIZES]) for a in {"memrl", *algos}}
    budget = T * cost["memrl"]
    out = {}
    for a in algos:
        settings = settings_of(compose(base_overrides(a, extra)))
        n = max(1, round(budget / cost[a]))
        per_batch = settings["B"] * settings["D"] * settings["H"]
        settings.update(iterations=n, batches_per_iteration=cost[a], transitions=n * cost[a] * per_batch,
                        eval_interval=max(1, n // 5))
        out[a] = settings
    return T, out


# keys that may differ between a cached run and the job without making the run another experiment: a run
# trained for fewer iterations is continued from its checkpoint (as _common.run_trainings does)
RESUMABLE = {"iterations", "eval_interval", "checkpoint_interval", "progress", "resume"}


def changed_settings(out: Path, overrides: list[str]) -> list[str]:
    """Top-level config keys whose values differ between the run in ``out`` (its checkpoint) and ``overrides``.

    The preset is tuned while results are made: a cached run of older values must be retrained, not reused.
    """
    from omegaconf import OmegaConf

    from memrl_trl.checkpoint import load_checkpoint

    ckpt = out / "checkpoints" / "last.pt"
    if not ckpt.exists():
        return []
    saved = load_checkpoint(ckpt).get("config", {})
    now = OmegaConf.to_container(compose(overrides), resolve=True)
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


def evaluate(run: Path, name: str, max_steps: int, repeats: int, init: str = "run") -> dict:
    """``evaluate_run`` on the held-out goals, cached in ``run/eval_point_nav/<name>.json`` while it is newer
    than the checkpoints it read and has the requested k and repeats."""
    from memrl_trl.evaluate import evaluate_run

    out = run / "eval_point_nav"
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
    """Mean and 95% CI over seeds (Student t, unclipped) at each k, of each seed's mean over goals and repeats."""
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
    """The computed target lines: each has a key, met (bool or None when it cannot be computed) and its text."""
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


def markdown(data: dict, stem: str) -> str:
    KE, K, n = data["eval_steps"], data["K"], len(data["seeds"])
    band = "mean [95% CI over seeds, Student t]" if n > 1 else "mean (1 seed: no CI)"
    ks = [f"k={k}" + (" = K" if k == K else "") for k in range(1, KE + 1)]
    header = "| method | k=0 (before adaptation) | " + " | ".join(ks) + " | wall time per run |"
    rule = "|" + "---|" * (KE + 3)
    s = data["settings"]
    lines = [f"### 2-D navigation: MEMRL and the baselines on {data['num_goals']} held-out goals", "",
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
        lines += ["", f"{what} after k inner steps, {band}, {n} seed(s), {data['repeats']} adaptation(s) per goal:",
                  "", header, rule]
        for label, row in data["rows"].items():
            wall = data["wall_time_s"].get(row["algo"]) if row["kind"] == "own" else None
            cells = [_cell(row, metric, k, n) for k in range(KE + 1)]
            lines.append(f"| {label} | " + " | ".join(cells) + f" | {_seconds(wall)} |")
    lines += ["", f"Targets (undiscounted return, k = {data['target_k']}):", ""]
    lines += [f"- {t['text']}" for t in data["targets"]]
    lines += ["", f"![{stem}]({stem}.png)"]
    return "\n".join(lines) + "\n"


def evaluate_rows(name: str, algos: list[str], seeds: list[int], KE: int, repeats: int, cross: bool) -> dict:
    """Every row of the tables: ``label -> {"kind", "algo", "per_seed"}`` (one ``evaluate_run`` result per seed).

    Rows: each algorithm's w adapted its own way ("own"); with MEMRL trained, a random init adapted by MEMRL's
    solver ("random") and, with ``cross``, each baseline's w adapted by MEMRL's solver ("cross").
    """
    rows = {}
    for a in algos:
        rows[f"{a} (own adaptation)"] = {"kind": "own", "algo": a, "per_seed": [
            evaluate(run_dir(name, f"{a}_seed_{s}"), "held_out", KE, repeats) for s in seeds]}
    if "memrl" not in algos:
        return rows
    memrl = [run_dir(name, f"memrl_seed_{s}") for s in seeds]
    rows["random init"] = {"kind": "random", "algo": None, "per_seed": [
        evaluate(r, "held_out_random", KE, repeats, "random") for r in memrl]}
    for a in (a for a in algos if cross and a != "memrl"):
        rows[f"{a} w, MEMRL's adaptation"] = {"kind": "cross", "algo": a, "per_seed": [
            evaluate(r, f"held_out_{a}_w", KE, repeats, str(run_dir(name, f"{a}_seed_{s}")))
            for r, s in zip(memrl, seeds)]}
    return rows


def main(argv=None) -> dict:
    args = parse_args(argv)
    name = "point_nav" + ("_quick" if args.quick else "")
    extra = QUICK if args.quick else []
    memrl_cfg = compose(base_overrides("memrl", extra))
    K = int(memrl_cfg.inner.steps)
    KE = K if args.eval_steps is None else args.eval_steps
    T, settings = plan(args.algos, extra, args.iterations)
    jobs = {f"{a}_seed_{s}": [*base_overrides(a, extra), f"iterations={c['iterations']}",
                              f"eval_interval={c['eval_interval']}", f"checkpoint_interval={c['eval_interval']}",
                              f"seed={s}"]
            for a, c in settings.items() for s in args.seeds}
    summaries = train_runs(name, jobs, args.workers, args.fresh)

    evaluated = evaluate_rows(name, args.algos, args.seeds, KE, args.repeats, args.cross)
    rows = {label: {"kind": r["kind"], "algo": r["algo"], "adapted_by": r["per_seed"][0]["algo"],
                    **aggregate(r["per_seed"])} for label, r in evaluated.items()}
    own = {r["algo"]: label for label, r in rows.items() if r["kind"] == "own"}
    wall_per_seed = {a: [summaries[f"{a}_seed_{s}"]["wall_time_s"] for s in args.seeds] for a in args.algos}
    wall = {a: statistics.fmean(w) for a, w in wall_per_seed.items()}
    goals = next(iter(evaluated.values()))["per_seed"][0]["goals"]
    data = {
        "command": command(), "commit": git_commit(), "machine": machine(),
        "quick": args.quick, "seeds": args.seeds, "algos": args.algos, "iterations_memrl": T, "K": K,
        "eval_steps": KE, "repeats": args.repeats, "target_k": min(K, KE), "gamma": float(memrl_cfg.gamma),
        "num_goals": len(goals), "goals": goals, "settings": settings, "overrides": jobs,
        "wall_time_s": wall, "wall_time_s_per_seed": wall_per_seed,
        "learning_curves": {a: [learning_curve(run_dir(name, f"{a}_seed_{s}"), c["batches_per_iteration"],
                                               c["B"] * c["D"] * c["H"]) for s in args.seeds]
                            for a, c in settings.items()},
        "rows": rows,
    }
    data["targets"] = targets(rows, own, data["target_k"], wall, len(args.seeds))
    write_outputs(data, args.out, name)
    return data


def write_outputs(data: dict, out: Path, stem: str) -> None:
    from memrl_trl.plotting import plot_adaptation_curves

    out.mkdir(parents=True, exist_ok=True)
    metric = "sampled_undiscounted_return"
    # the figure shows each method adapted its own way and the random init (the cross rows are in the tables)
    curves = {label: {"steps": r["steps"], f"{metric}_mean": r[f"{metric}_mean"], "ci95": r[f"{metric}_ci95"]}
              for label, r in data["rows"].items() if "MEMRL's adaptation" not in label}
    plot_adaptation_curves(curves, out / f"{stem}.png", K=data["K"], metric=metric,
                           title=f"{data['num_goals']} held-out goals, {len(data['seeds'])} seed(s)"
                                 + (", band: 95% CI" if len(data["seeds"]) > 1 else ""))
    (out / f"{stem}.json").write_text(json.dumps(data, indent=2))
    text = markdown(data, stem)
    (out / f"{stem}.md").write_text(text)
    print(text)
    print(f"wrote {out / stem}.json, .md and .png", flush=True)


if __name__ == "__main__":
    main()
