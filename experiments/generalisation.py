"""Item 3 of issue 5: meta-train on the uniform goal distribution (train split), adapt to held-out goals.

    python experiments/generalisation.py                 # 3 seeds (see --help for the budget knobs)

For each seed: MEMRL with the tuned preset on ``tasks=uniform`` (97 training cells; the 24 held-out cells are
never sampled in training), and the multi-task policy-gradient baseline (``algo=multitask``) on the same split
with the same number of sampled transitions. Then ``python -m memrl_trl.evaluate`` measures, on every
held-out goal, the exact normalized return against inner steps k = 0..3K of MEMRL's adaptation (the tuned
inner solver on F̃_i(θ; w0), anchored at the starting point w0) from three starting points:

* the meta-learned w (MEMRL's run),
* a random initialisation of the same policy (one fresh draw per repeat),
* the multi-task w (the multitask run's checkpoint),
* with ``--baselines reptile fomaml [maml]`` (item 4): the w each of those meta-algorithms learns on the same
  split, at the same number of sampled transitions as MEMRL (iterations scaled by the batches one iteration
  draws, as in ``baselines.py``; their shared choices are ``baselines.py --setting tuned``'s).

Every starting point gets the same adaptation, so the curves differ only in where adaptation starts.
Writes ``experiments/results/generalisation.{json,md,png}`` (the table: mean and 95% CI over seeds).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, ci95, compose, mean_std, run_dir, run_trainings, write_result  # noqa: E402
from baselines import batches_per_iteration, check_equal_batches, overrides_for  # noqa: E402

BASELINES = ("reptile", "fomaml", "maml")


def _inner_of(cfg) -> str:
    """The inner solver and estimator of a run's config, in words."""
    opt = cfg.inner.get("optimizer")
    solver = "plain ascent" if opt is None else str(opt._target_).rsplit(".", 1)[-1]
    return (f"{solver}, K = {cfg.inner.steps}, β = {cfg.inner.beta}, entropy bonus {cfg.estimator.entropy_coeff}, "
            f"D = {cfg.env.num_trajectories}")


def _spans(ks: list[int]) -> str:
    """[1, 2, 3, 7] → "k = 1-3, 7"."""
    if not ks:
        return ""
    runs, start = [], ks[0]
    for prev, k in zip(ks, [*ks[1:], None]):
        if k is None or k != prev + 1:
            runs.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = k
    return "k = " + ", ".join(runs)


def _evaluate(run: Path, init: str, out: Path, name: str, max_steps: int, repeats: int, extra: list[str]) -> dict:
    from memrl_trl.evaluate import evaluate_run

    cached = out / f"{name}.json"
    if cached.exists():
        return json.loads(cached.read_text())
    return evaluate_run(run, ["tasks.num_eval_tasks=null", f"eval.init={init}", f"eval.max_steps={max_steps}",
                              f"eval.repeats={repeats}", f"eval.out={out}", f"eval.name={name}", *extra])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--iterations", type=int, default=300, help="MEMRL meta-iterations T on the uniform split")
    p.add_argument("--experiment", default="tuned", help="the MEMRL preset")
    p.add_argument("--repeats", type=int, default=3, help="independent adaptations per goal and starting point")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--fresh", action="store_true")
    p.add_argument("--quick", action="store_true", help="1 seed, a few iterations (a smoke test of the script)")
    p.add_argument("--baselines", nargs="*", default=[], choices=BASELINES,
                   help="also meta-train these on the split (equal sampled transitions) and adapt from their w")
    p.add_argument("overrides", nargs="*", help="extra train.py overrides for the MEMRL runs")
    args = p.parse_intermixed_args(argv)
    seeds = args.seeds[:1] if args.quick else args.seeds
    T = 4 if args.quick else args.iterations
    repeats = 1 if args.quick else args.repeats
    quick = ["inner.steps=2", "env.num_trajectories=4", "policy.hidden=16", "tasks.num_eval_tasks=3",
             "eval_interval=2"] if args.quick else []
    name = "generalisation" + ("_quick" if args.quick else "")

    memrl = [f"experiment={args.experiment}", "tasks=uniform", f"iterations={T}", "progress=false",
             *args.overrides, *quick]
    cfg = compose(memrl)
    K = int(cfg.inner.steps)
    # the multitask baseline draws one batch per iteration where MEMRL draws K: K·T iterations sample as much
    B = int(cfg.algo.meta_batch_size)
    # the tuned preset with algo=multitask, as baselines.py builds it (the preset's batch, estimator and Adam on
    # the meta-direction): a hand copy of those values is what once left the baselines with half the data
    multitask = [*overrides_for("multitask", "tuned"), "tasks=uniform", f"algo.meta_batch_size={B}",
                 f"iterations={K * T}", "progress=false", f"eval_interval={max(1, K * T // 10)}",
                 f"checkpoint_interval={max(1, K * T // 10)}", *quick]
    check_equal_batches({"memrl": memrl, "multitask": multitask})
    # item 4's baselines: the choices of `baselines.py --setting tuned` that apply to them, on the same split and
    # B, with iterations scaled so that every method samples as many transitions as MEMRL's T iterations
    baselines, iterations, batches = {}, {}, {}
    if args.baselines:
        c_memrl = batches_per_iteration(memrl)
        for a in args.baselines:
            base = [*overrides_for(a, "tuned"), "tasks=uniform", f"algo.meta_batch_size={B}", *quick]
            check_equal_batches({"memrl": memrl, a: base})
            batches[a] = batches_per_iteration(base)
            iterations[a] = n = max(1, round(T * c_memrl / batches[a]))
            baselines[a] = [*base, f"iterations={n}", "progress=false", f"eval_interval={max(1, n // 10)}",
                            f"checkpoint_interval={max(1, n // 10)}"]
    jobs = {}
    for s in seeds:
        jobs[f"memrl_seed_{s}"] = [*memrl, f"seed={s}"]
        jobs[f"multitask_seed_{s}"] = [*multitask, f"seed={s}"]
        for a, overrides in baselines.items():
            jobs[f"{a}_seed_{s}"] = [*overrides, f"seed={s}"]
    run_trainings(name, jobs, workers=args.workers, fresh=args.fresh)

    max_steps = 3 * K
    curves: dict[str, list[dict]] = {"meta-learned w (MEMRL)": [], "random init": [], "multitask w": [],
                                     **{f"{a} w": [] for a in baselines},
                                     **{f"{a} w, {a}'s own adaptation": [] for a in baselines}}
    for s in seeds:
        run = run_dir(name, f"memrl_seed_{s}")
        out = run / "eval"
        ev = quick[3:4]
        curves["meta-learned w (MEMRL)"].append(_evaluate(run, "run", out, "held_out_meta", max_steps, repeats, ev))
        curves["random init"].append(_evaluate(run, "random", out, "held_out_random", max_steps, repeats, ev))
        curves["multitask w"].append(_evaluate(run, str(run_dir(name, f"multitask_seed_{s}")), out,
                                               "held_out_multitask", max_steps, repeats, ev))
        for a in baselines:
            curves[f"{a} w"].append(_evaluate(run, str(run_dir(name, f"{a}_seed_{s}")), out, f"held_out_{a}",
                                              max_steps, repeats, ev))
            # the baseline's w adapted the baseline's own way (its inner solver and estimator, no proximal
            # term): not the fixed protocol above, but what the baseline itself would deliver on these goals
            own = run_dir(name, f"{a}_seed_{s}")
            curves[f"{a} w, {a}'s own adaptation"].append(_evaluate(own, "run", own / "eval", "held_out_own",
                                                                    max_steps, repeats, ev))

    ks = list(range(max_steps + 1))
    agg = {}
    for label, runs in curves.items():
        per_seed = [r["normalized_return_mean"] for r in runs]          # [seeds][k]
        agg[label] = {
            "steps": ks,
            "normalized_return_mean": [mean_std([c[k] for c in per_seed])[0] for k in ks],
            "std_over_seeds": [mean_std([c[k] for c in per_seed])[1] for k in ks],
            "ci95": [[ci95([c[k] for c in per_seed])[0] for k in ks], [ci95([c[k] for c in per_seed])[1] for k in ks]],
            "per_seed": per_seed,
            "min_over_goals_per_seed": [r["normalized_return_min_over_goals"] for r in runs],
        }
    goals = curves["meta-learned w (MEMRL)"][0]["goals"]
    meta, rand, mt = (agg[k]["normalized_return_mean"] for k in ("meta-learned w (MEMRL)", "random init",
                                                                  "multitask w"))
    target = {
        "memrl_ge_0.8_at_K": meta[K] >= 0.8,
        "memrl_above_random_every_k_ge_1": all(meta[k] > rand[k] for k in ks[1:]),
        "memrl_above_multitask_every_k_ge_1": all(meta[k] > mt[k] for k in ks[1:]),
    }

    from memrl_trl.plotting import plot_adaptation_curves

    RESULTS.mkdir(parents=True, exist_ok=True)
    plot_adaptation_curves(agg, RESULTS / f"{name}.png", K=K,
                           title=f"{len(goals)} held-out goals, {len(seeds)} seeds (band: 95% CI over seeds)")
    show = sorted({0, 1, 2, K // 2, K, 2 * K, max_steps})
    lines = [f"### Generalisation to {len(goals)} held-out goals (tasks=uniform, {len(seeds)} seeds, "
             f"{repeats} adaptations per goal)", "",
             f"MEMRL: experiment={args.experiment}, T={T} meta-iterations on the 97 training cells; multitask: "
             f"{K * T} iterations" + "".join(f"; {a}: {iterations[a]} iterations" for a in baselines)
             + f" (the same number of sampled transitions). Each starting point is adapted by "
             f"MEMRL's inner solver (K={K} in training). Exact normalized return, mean over held-out goals, "
             "mean [95% CI over seeds, Student t, clipped to [0, 1]]:", "",
             "| starting point | " + " | ".join(f"k={k}" for k in show) + " |", "|" + "---|" * (len(show) + 1)]
    for label, a in agg.items():
        lines.append(f"| {label} | " + " | ".join(f"{a['normalized_return_mean'][k]:.3f} [{a['ci95'][0][k]:.3f}, "
                                                  f"{a['ci95'][1][k]:.3f}]" for k in show) + " |")
    def above_from(ref: list[float]) -> int | None:
        """The first k from which MEMRL's curve stays above ``ref`` (None if it ends below)."""
        ks_below = [k for k in ks if meta[k] <= ref[k]]
        last = max(ks_below, default=-1)
        return None if last == ks[-1] else last + 1

    from_random, from_multitask = above_from(rand), above_from(mt)
    target["memrl_above_random_from_k"] = from_random
    target["memrl_above_multitask_from_k"] = from_multitask
    own_at_or_above = {}
    for a in baselines:
        target[f"memrl_above_{a}_from_k"] = above_from(agg[f"{a} w"]["normalized_return_mean"])
        own = agg[f"{a} w, {a}'s own adaptation"]["normalized_return_mean"]
        own_at_or_above[a] = [k for k in ks[1:] if own[k] >= meta[k]]
    target["baseline_own_adaptation_at_or_above_memrl_at_k"] = own_at_or_above
    lines += ["", f"MEMRL's curve is above the random initialisation's for every k ≥ {from_random} and above the "
              f"multitask w's for every k ≥ {from_multitask}" + "".join(
                  f", above the {a} w's for every k ≥ {target[f'memrl_above_{a}_from_k']}" for a in baselines)
              + "; held-out goals whose adaptation from the meta-learned "
              "w ends lowest at k = K: " + ", ".join(
                  f"{tuple(g)} {v:.2f}" for g, v in sorted(
                      zip(goals, [sum(r["normalized_return_per_goal"][i][K] for r in curves["meta-learned w (MEMRL)"])
                                  / len(seeds) for i in range(len(goals))]), key=lambda x: x[1])[:3]) + ".",
              "", "The multitask references collapse to a deterministic policy (seed 0: straight to (5, 0) and "
              "stay; multi-task PG on goals spread over the whole grid settles on one deterministic path); in "
              "float32 its softmax is saturated on most cells, every sampled trajectory is the same, and the "
              "leave-one-out estimate and the entropy bonus's gradient are zero, so adaptation cannot leave it "
              "(a flat curve).",
              *(["", "Rows \"<algo> w\" adapt each baseline's w with MEMRL's inner solver (the fixed protocol of "
                 "this table); rows \"<algo> w, <algo>'s own adaptation\" adapt it with that algorithm's own inner "
                 "steps (policy-gradient steps without the proximal term, with the inner solver, K, β and "
                 "estimator its run trained with: " + "; ".join(
                     f"{a}: {_inner_of(compose(baselines[a]))}" for a in baselines) + "), i.e. what that baseline "
                 "delivers on its own terms. " + " ".join(
                     f"{a}'s own adaptation is at or above MEMRL's mean curve at "
                     f"{_spans(own_at_or_above[a]) or 'no k ≥ 1'}." for a in baselines)] if baselines else []),
              "", "Targets of issue 5: " + ", ".join(f"{k}: {'met' if v else 'MISSED'}" for k, v in target.items()
                                                    if isinstance(v, bool)),
              *(["", "Why the meta-learned w starts below the random init at k = 1 (from its unsaturated, near-uniform "
                 "start a random network gains more from one inner step, with any of the inner solvers tried), and "
                 "the training-side and inner-solver changes tried: `generalisation_exploration.md`."]
                if from_random not in (0, 1) else []),
              "", f"![{name}]({name}.png)"]
    data = {"seeds": seeds, "iterations_memrl": T, "iterations_multitask": K * T, "K": K, "goals": goals,
            "repeats": repeats, "curves": agg, "targets": target, "memrl_overrides": memrl,
            "multitask_overrides": multitask, "baseline_overrides": baselines,
            "iterations_baselines": iterations, "batches_per_iteration_baselines": batches}
    write_result(name, data, "\n".join(lines))
    return data


if __name__ == "__main__":
    main()
