"""Tabulate a Hydra multirun of train.py: one row per swept configuration, seeds pooled.

    python train.py -m experiment=tuned_sweep                     # the sweep (see conf/experiment/tuned_sweep.yaml)
    python experiments/sweep_report.py multirun/tuned_sweep       # -> experiments/results/tuned_sweep.{json,md}

Each run dir holds ``.hydra/overrides.yaml`` and ``summary.json``, both written by the run itself while it held the
run dir's lock (the overrides of the last segment that ran, so a refused or concurrent command in that dir leaves
them as they were); the seed is the summary's, the one the run used. Rows are sorted by the mean over seeds of
the lowest per-task exact normalized adapted return at the last iteration (the issue's "every task" target),
then by the mean over tasks.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import mean_std, write_result  # noqa: E402

IGNORED = ("seed", "experiment", "progress", "hydra.")


def collect(sweep_dir: Path) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for summary_file in sorted(sweep_dir.glob("*/summary.json")):
        run = summary_file.parent
        overrides = yaml.safe_load((run / ".hydra" / "overrides.yaml").read_text())
        key = tuple(sorted(o for o in overrides if not o.startswith(IGNORED)))
        s = json.loads(summary_file.read_text())
        seed = s["seed"]
        tasks = [t["normalized_adapted_return"] for t in s["tasks"]]
        groups[key].append({"seed": seed, "run": run.name, "tasks": tasks, "wall_time_s": s["wall_time_s"]})
    return groups


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep_dir", type=Path)
    p.add_argument("--name", default="tuned_sweep", help="stem of the result files")
    p.add_argument("--sweep-command", default="python train.py -m experiment=tuned_sweep",
                   help="how the runs were made (written into the report)")
    args = p.parse_args(argv)
    groups = collect(args.sweep_dir)
    if not groups:
        raise SystemExit(f"no */summary.json under {args.sweep_dir}: run the sweep first "
                         f"(python train.py -m experiment=tuned_sweep).")
    rows = []
    for key, runs in groups.items():
        mins = [min(r["tasks"]) for r in runs]
        means = [sum(r["tasks"]) / len(r["tasks"]) for r in runs]
        rows.append({"config": list(key), "seeds": [r["seed"] for r in runs],
                     "min_task_mean_over_seeds": mean_std(mins)[0],
                     "worst_task_any_seed": min(mins), "task_mean": mean_std(means),
                     "per_seed_per_task": [r["tasks"] for r in runs],
                     "wall_time_s": [r["wall_time_s"] for r in runs]})
    rows.sort(key=lambda r: (-r["min_task_mean_over_seeds"], -r["task_mean"][0]))
    lines = [f"### Sweep {args.sweep_dir.name}: exact normalized adapted return at the last iteration", "",
             "| configuration | seeds | mean over tasks (± std over seeds) | worst task, mean over seeds | "
             "worst task, any seed | per seed: per task |", "|---|---|---|---|---|---|"]
    for r in rows:
        per_seed = "; ".join("[" + ", ".join(f"{v:.2f}" for v in t) + "]" for t in r["per_seed_per_task"])
        lines.append(f"| {' '.join(r['config'])} | {len(r['seeds'])} | "
                     f"{r['task_mean'][0]:.3f} ± {r['task_mean'][1]:.3f} | {r['min_task_mean_over_seeds']:.3f} | "
                     f"{r['worst_task_any_seed']:.3f} | {per_seed} |")
    lines += ["", f"Runs: `{args.sweep_command}` ({sum(len(r['seeds']) for r in rows)} runs in {args.sweep_dir})."]
    data = {"sweep_dir": str(args.sweep_dir), "sweep_command": args.sweep_command, "rows": rows}
    write_result(args.name, data, "\n".join(lines))
    return data


if __name__ == "__main__":
    main()
