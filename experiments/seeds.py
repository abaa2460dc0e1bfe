"""Items 1 and 2 of issue 5: an experiment preset over 5 seeds, exact normalized returns at t = 0 and t = T.

    python experiments/seeds.py --experiment paper      # the paper's literal values   (~20 s a run alone)
    python experiments/seeds.py --experiment tuned      # the recommended preset        (~1.5 min a run alone)

For each seed, ``python train.py experiment=<name> seed=<s>`` (cached under ``outputs/experiments/``). The
table reports, per task and averaged over the tasks, the exact normalized return J_i/J*_i of the meta-policy
w ("meta") and of the adapted policy θ̃_i ("adapted", the configured inner solver from w on fresh samples),
at t = 0 and at t = T (mean ± std over seeds), whether every seed's greedy adapted path reaches every goal, and
the issue's targets. Figures: the paper's Figure 1 panels (greedy adapted paths at t = 0 and t = T, and the
per-task reward curves) of seed 0, and the normalized adapted return against t with its spread over seeds.

Writes ``experiments/results/<name>.{json,md,png}`` (``<name>`` is ``--name``, by default ``<experiment>_seeds``)
and seed 0's Figure 1 panels ``<name>_seed0_navigation.png`` and ``<name>_seed0_reward_curves.png``.

    python experiments/seeds.py --experiment plain_step --name plain_step_centre_seeds env.start=[0,0]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, fmt, mean_std, run_dir, run_trainings, write_result  # noqa: E402

TARGET_MEAN, TARGET_MIN = 0.9, 0.8
LOST = 0.9          # a seed with a task below this is counted apart: the share of seeds that lose a goal


def _reaches(path, goal) -> tuple[bool, bool]:
    """(the greedy path visits the goal, it ends there)."""
    cells = [tuple(c) for c in path]
    return tuple(goal) in cells, cells[-1] == tuple(goal)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experiment", default="paper", help="conf/experiment/<name>.yaml (paper, tuned, ...)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--workers", type=int, default=1, help="parallel training processes")
    p.add_argument("--fresh", action="store_true", help="retrain even if a cached run exists")
    p.add_argument("--quick", action="store_true", help="2 seeds, 10 iterations (a smoke test of the script)")
    p.add_argument("--name", default=None,
                   help="results and runs name (default <experiment>_seeds); e.g. plain_step_centre_seeds for a "
                        "variant set by overrides, so it does not share the preset's cache and page")
    p.add_argument("overrides", nargs="*", help="extra train.py overrides for every run")
    args = p.parse_args(argv)
    seeds = args.seeds[:2] if args.quick else args.seeds
    extra = [*args.overrides, *(["iterations=10", "eval_interval=5"] if args.quick else [])]
    name = (args.name or f"{args.experiment}_seeds") + ("_quick" if args.quick else "")
    jobs = {f"seed_{s}": [f"experiment={args.experiment}", f"seed={s}", "progress=false", *extra] for s in seeds}
    summaries = run_trainings(name, jobs, workers=args.workers, fresh=args.fresh)

    histories = {tag: json.loads((run_dir(name, tag) / "eval_history.json").read_text()) for tag in jobs}
    first_tag = next(iter(jobs))
    goals = [t["goal"] for t in summaries[first_tag]["tasks"]]
    T = summaries[first_tag]["iterations"]
    n_tasks = len(goals)

    def per_seed(entry_index: int, key: str) -> list[list[float]]:
        return [histories[tag][entry_index][key] for tag in jobs]        # [seeds][tasks]

    table = {}
    for when, idx in (("t=0", 0), (f"t={T}", -1)):
        for kind, key in (("meta", "normalized_meta_return"), ("adapted", "normalized_adapted_return")):
            vals = per_seed(idx, key)
            table[f"{kind} {when}"] = {
                "per_task": [mean_std([v[i] for v in vals]) for i in range(n_tasks)],
                "task_mean": mean_std([sum(v) / n_tasks for v in vals]),
                "per_seed": vals,
            }
    final = table[f"adapted t={T}"]["per_seed"]
    reach = [[_reaches(path, g) for path, g in zip(histories[tag][-1]["paths"], goals)] for tag in jobs]
    target = {
        "adapted_mean_per_task_ge_0.9": all(m >= TARGET_MEAN for m, _ in table[f"adapted t={T}"]["per_task"]),
        "no_seed_below_0.8": all(v >= TARGET_MIN for s in final for v in s),
        "greedy_paths_reach_every_goal": all(r[0] for s in reach for r in s),
        "greedy_paths_end_on_every_goal": all(r[1] for s in reach for r in s),
    }
    wall = [summaries[t]["wall_time_s"] for t in jobs]

    # markdown table
    head = "| | " + " | ".join(f"task {i} {tuple(g)}" for i, g in enumerate(goals)) + " | mean over tasks |"
    lines = [f"### experiment={args.experiment}: exact normalized returns, {len(seeds)} seeds (mean ± std)", "",
             head, "|" + "---|" * (n_tasks + 2)]
    for row, v in table.items():
        lines.append(f"| {row} | " + " | ".join(fmt(*x) for x in v["per_task"]) + f" | {fmt(*v['task_mean'])} |")
    worst = min(v for s in final for v in s)
    task_min = [min(v[i] for v in final) for i in range(n_tasks)]
    lines.append(f"| adapted t={T}, lowest seed | " + " | ".join(f"{m:.3f}" for m in task_min) + " | |")
    lowest = [min(v) for v in final]                                    # each seed's worst task
    below = sum(m < LOST for m in lowest)
    lines += ["", f"Lowest task per seed at t={T}: " + ", ".join(f"{m:.3f}" for m in lowest) +
              f". Seeds with any task below {LOST}: {below} of {len(lowest)}.",
              "", f"Lowest adapted return of any task and seed at t={T}: {worst:.3f}. "
              f"Greedy adapted paths reach every goal in every seed: {target['greedy_paths_reach_every_goal']} "
              f"(end on it: {target['greedy_paths_end_on_every_goal']}).",
              f"Targets of issue 5 (adapted ≥ {TARGET_MEAN} per task on average, no seed below {TARGET_MIN}, "
              f"paths reach the goals): " + ", ".join(f"{k}: {'met' if v else 'MISSED'}" for k, v in target.items()),
              f"Wall time per run: median {sorted(wall)[len(wall) // 2]:.0f} s (runs may have shared the CPU).",
              "", f"![{name}]({name}.png)"]

    RESULTS.mkdir(parents=True, exist_ok=True)
    _plot(histories, goals, RESULTS / f"{name}.png", args.experiment)
    figs = run_dir(name, first_tag) / "figures"
    for fig in ("navigation", "reward_curves"):
        if (figs / f"{fig}.png").exists():
            shutil.copy(figs / f"{fig}.png", RESULTS / f"{name}_seed{seeds[0]}_{fig}.png")
            lines.append(f"![seed {seeds[0]} {fig}]({name}_seed{seeds[0]}_{fig}.png)")
    data = {"experiment": args.experiment, "seeds": seeds, "iterations": T, "goals": goals,
            "table": {k: {"per_task_mean_std": v["per_task"], "task_mean_mean_std": v["task_mean"],
                          "per_seed_per_task": v["per_seed"]} for k, v in table.items()},
            "greedy_paths_reach_goal_per_seed": [[r[0] for r in s] for s in reach],
            "greedy_paths_end_on_goal_per_seed": [[r[1] for r in s] for s in reach],
            "adapted_lowest_task_per_seed": lowest, "adapted_lowest_seed_per_task": task_min,
            f"seeds_with_a_task_below_{LOST}": below,
            "targets": target, "wall_time_s": wall, "extra_overrides": extra}
    write_result(name, data, "\n".join(lines))
    return data


def _plot(histories: dict, goals, path, experiment: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    its = [e["iteration"] for e in next(iter(histories.values()))]
    for i, g in enumerate(goals):
        vals = [[h[j]["normalized_adapted_return"][i] for h in histories.values()] for j in range(len(its))]
        mean = [sum(v) / len(v) for v in vals]
        ax.plot(its, mean, "-o", ms=3, color=colors[i], label=f"task {i} {tuple(g)}: adapted θ̃")
        ax.fill_between(its, [min(v) for v in vals], [max(v) for v in vals], color=colors[i], alpha=0.15, lw=0)
        meta = [sum(h[j]["normalized_meta_return"][i] for h in histories.values()) / len(histories)
                for j in range(len(its))]
        ax.plot(its, meta, "--", color=colors[i], lw=1)
    ax.axhline(0.9, color="k", ls=":", lw=1)
    ax.set(xlabel="iteration t", ylabel="exact normalized return J_i / J*_i", ylim=(0, 1.05),
           title=f"experiment={experiment}: mean over {len(histories)} seeds (band: min..max; dashed: meta w)")
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
