"""Item 4 of issue 5: MEMRL against MAML, FO-MAML, Reptile and multi-task PG at an equal number of samples.

    python experiments/baselines.py --setting paper     # every algorithm with the paper's values (~10 min)
    python experiments/baselines.py --setting tuned --workers 2   # the tuned preset's choices (~1.5 h here)

Every algorithm runs on the paper's 3 tasks with the same env, policy, estimator and evaluation; only the
meta-algorithm changes (``algo=<name>``). Budgets are equal in sampled transitions: an algorithm that draws
c batches of B·D·H transitions per meta-iteration (MEMRL and Reptile: K; MAML and FO-MAML: K + 1; multitask: 1,
counted by running one iteration) gets round(T_memrl · c_memrl / c) iterations. The exact normalized adapted
return at the end (each algorithm adapting its own way: MEMRL's proximal inner solve, K plain policy-gradient
steps for the others) is reported per task with a 95% confidence interval over seeds (Student t), and plotted
against the number of sampled transitions.

``--setting paper``: ``experiment=paper`` for all (K = 8, β = 0.02, D = 10, α = 0.1 or Reptile's ε = 0.2).
``--setting tuned``: MEMRL is ``experiment=tuned``; the others are ``experiment=tuned algo=<name>``, so they
inherit every choice of that preset that is not the meta-algorithm's own (its D, width, start, estimator with the
leave-one-out baseline and the entropy bonus, the Adam inner solver with its K and β) and get Adam on their
meta-direction at the preset's learning rate. MAML differentiates through plain inner steps, so the preset's
regime gives it the plain solver (β = 0.02) at the preset's K and no entropy bonus (``conf/regime/tuned/``).
Every algorithm's batch is checked to hold as many transitions as MEMRL's, so equal batches mean equal samples.
Writes ``experiments/results/baselines_<setting>.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, ci95, compose, mean_std, run_dir, run_trainings, write_result  # noqa: E402

ALGOS = ("memrl", "maml", "fomaml", "reptile", "multitask")
ADAM = "{_target_:torch.optim.Adam,_partial_:true}"


def overrides_for(algo: str, setting: str) -> list[str]:
    if setting == "paper":
        return ["experiment=paper", f"algo={algo}"]
    if algo == "memrl":
        return ["experiment=tuned"]
    # built on the preset itself, not on a copy of its values: a copy went stale when the preset moved to D = 40
    # and left the baselines with half of MEMRL's samples per batch
    tuned = compose(["experiment=tuned"])
    lr = f"algo.epsilon={tuned.algo.alpha}" if algo == "reptile" else f"algo.alpha={tuned.algo.alpha}"
    # MAML's plain solver (regime/tuned/tuned_maml.yaml) takes sgd.yaml's K = 8; the preset's K keeps the
    # adaptation data equal
    steps = [f"inner.steps={tuned.inner.steps}"] if algo == "maml" else []
    return ["experiment=tuned", f"algo={algo}", f"algo.meta_optimizer={ADAM}", lr, *steps]


def transitions_per_batch(overrides: list[str]) -> int:
    """B·D·H: the transitions of one sampled batch under ``overrides``."""
    cfg = compose(overrides)
    return int(cfg.algo.meta_batch_size) * int(cfg.env.num_trajectories) * int(cfg.env.horizon)


def check_equal_batches(configs: dict[str, list[str]]) -> int:
    """The common B·D·H of ``configs`` (name → overrides); raises if they differ, where equal batches would not
    mean equal sampled transitions."""
    sizes = {name: transitions_per_batch(o) for name, o in configs.items()}
    if len(set(sizes.values())) != 1:
        raise ValueError(f"the algorithms' batches differ in size (B·D·H per algorithm: {sizes}), so scaling "
                         "iterations by batches would not equalise sampled transitions; give them the same "
                         "algo.meta_batch_size, env.num_trajectories and env.horizon")
    return next(iter(sizes.values()))


def batches_per_iteration(overrides: list[str]) -> int:
    """Batches of B·D·H transitions one meta-iteration draws (counted on one iteration of the real config)."""
    from memrl_trl.trainer import build

    cfg = compose([*overrides, "logger=none", "progress=false"])
    parts = build(cfg)
    sampler = parts.train_sampler
    calls = 0
    original = sampler.sample

    def counting(params=None):
        nonlocal calls
        calls += 1
        return original(params)

    sampler.sample = counting
    try:
        sampler.set_tasks(parts.tasks.sample(cfg.algo.meta_batch_size, generator=parts.task_rng))
        parts.algo.step(sampler)
    finally:
        parts.close()
    return calls


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--setting", choices=("paper", "tuned"), default="paper")
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--fresh", action="store_true")
    p.add_argument("--quick", action="store_true", help="2 seeds, a tenth of the budget (a smoke test)")
    args = p.parse_args(argv)
    seeds = args.seeds[:2] if args.quick else args.seeds
    name = f"baselines_{args.setting}" + ("_quick" if args.quick else "")
    quick = ["policy.hidden=16", "env.num_trajectories=4"] if args.quick else []

    base = {a: [*overrides_for(a, args.setting), *quick] for a in args.algos}
    per_batch = check_equal_batches({"memrl": [*overrides_for("memrl", args.setting), *quick], **base})
    cost = {a: batches_per_iteration(base[a]) for a in args.algos}
    T_memrl = int(compose(overrides_for("memrl", args.setting)).iterations) // (10 if args.quick else 1)
    c_memrl = cost.get("memrl") or batches_per_iteration([*overrides_for("memrl", args.setting), *quick])
    iterations = {a: max(1, round(T_memrl * c_memrl / cost[a])) for a in args.algos}
    jobs = {}
    for a in args.algos:
        n = iterations[a]
        every = max(1, n // 12)
        for s in seeds:
            jobs[f"{a}_seed_{s}"] = [*base[a], f"iterations={n}", f"eval_interval={every}",
                                     f"checkpoint_interval={every}", "progress=false", f"seed={s}"]
    summaries = run_trainings(name, jobs, workers=args.workers, fresh=args.fresh)

    goals = next(iter(summaries.values()))["tasks"]
    goals = [t["goal"] for t in goals]
    table, curves = {}, {}
    for a in args.algos:
        finals = [[t["normalized_adapted_return"] for t in summaries[f"{a}_seed_{s}"]["tasks"]] for s in seeds]
        metas = [[t["normalized_meta_return"] for t in summaries[f"{a}_seed_{s}"]["tasks"]] for s in seeds]
        means = [sum(f) / len(f) for f in finals]
        table[a] = {
            "iterations": iterations[a], "batches_per_iteration": cost[a],
            "sampled_transitions": iterations[a] * cost[a] * per_batch,
            "adapted_per_task": [mean_std([f[i] for f in finals]) for i in range(len(goals))],
            "adapted_per_task_ci95": [ci95([f[i] for f in finals]) for i in range(len(goals))],
            "adapted_task_mean": mean_std(means), "adapted_task_mean_ci95": ci95(means),
            "meta_task_mean": mean_std([sum(m) / len(m) for m in metas]),
            "adapted_worst_task_any_seed": min(min(f) for f in finals),
            "per_seed_per_task": finals,
        }
        hist = [json.loads((run_dir(name, f"{a}_seed_{s}") / "eval_history.json").read_text()) for s in seeds]
        its = [e["iteration"] for e in hist[0]]
        vals = [[sum(h[j]["normalized_adapted_return"]) / len(goals) for h in hist] for j in range(len(its))]
        curves[a] = {"transitions": [t * cost[a] * per_batch for t in its], "mean": [mean_std(v)[0] for v in vals],
                     "ci95": [list(ci95(v)) for v in vals]}

    RESULTS.mkdir(parents=True, exist_ok=True)
    _plot(curves, RESULTS / f"{name}.png", args.setting, len(seeds))
    lines = [f"### MEMRL and the baselines, setting={args.setting}: exact normalized adapted return at the end "
             f"({len(seeds)} seeds, mean [95% CI, Student t, clipped to [0, 1]])", "",
             "| algo | iterations | sampled transitions | "
             + " | ".join(f"task {i} {tuple(g)}" for i, g in enumerate(goals))
             + " | mean over tasks | meta w (mean over tasks) |", "|" + "---|" * (len(goals) + 5)]
    for a, r in table.items():
        cells = [f"{m:.3f} [{lo:.3f}, {hi:.3f}]" for (m, _), (lo, hi) in zip(r["adapted_per_task"],
                                                                           r["adapted_per_task_ci95"])]
        lo, hi = r["adapted_task_mean_ci95"]
        lines.append(f"| {a} | {r['iterations']} | {r['sampled_transitions']:,} | " + " | ".join(cells)
                     + f" | {r['adapted_task_mean'][0]:.3f} [{lo:.3f}, {hi:.3f}] | {r['meta_task_mean'][0]:.3f} |")
    lines += ["", f"![{name}]({name}.png)"]
    data = {"setting": args.setting, "seeds": seeds, "goals": goals, "table": table, "curves": curves,
            "overrides": base, "transitions_per_batch": per_batch}
    write_result(name, data, "\n".join(lines))
    return data


def _plot(curves: dict, path, setting: str, n_seeds: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.3))
    for a, c in curves.items():
        ax.plot(c["transitions"], c["mean"], "-o", ms=3, label=a)
        ax.fill_between(c["transitions"], [lo for lo, _ in c["ci95"]], [hi for _, hi in c["ci95"]], alpha=0.15, lw=0)
    ax.set(xlabel="sampled transitions (training)", ylabel="exact normalized adapted return (mean over tasks)",
           ylim=(0, 1.05), title=f"setting={setting}: mean and 95% CI over {n_seeds} seeds")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
