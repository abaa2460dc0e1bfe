"""Rerun each headline number at a reduced size and read it against the published figure: one table.

    python experiments/reproduce.py --workers 2          # seed 0 of every headline, at full budget
    python experiments/reproduce.py --only grid_tuned point_nav_memrl
    python experiments/reproduce.py --quick --out /tmp/rep   # tiny sizes: a smoke test of the script (< 1 min)

The reduced size is one seed (seed 0) per headline instead of the published 3 or 5, each at the published budget,
so the rerun is the same experiment as the published seed 0. Two readings per row:

* **seed 0**: the rerun against the published seed 0. On the machine that published it, with the same code, the
  two agree to float rounding; code changes since (the per-task random streams, the grid's start) or another CPU
  give another draw.
* **within the spread**: whether the rerun lies in the 95% prediction interval of one more seed, from the published
  seeds: mean ± t_{0.975, n-1} · s · √(1 + 1/n). This, not the interval of the mean, is what one new seed should
  fall in 95% of the time; outside it, the published number no longer describes what the code does.

The headlines are the README's: the grid presets (the exact normalized adapted return J_i(θ̃_i)/J*_i, mean over
the paper's three goals; ``experiments/seeds.py``) and the peers' protocol on 2-D navigation and HalfCheetah-Vel
(the undiscounted return after one adaptation step on held-out tasks; ``experiments/peers_protocol.py``).

Writes ``<out>/reproduce.{json,md}`` (``--out``, default ``docs/results``) and, with the default ``--out``, the table
into ``docs/results/README.md`` between its ``reproduce`` markers. Runs live in ``outputs/experiments/reproduce``
and are reused when the script runs again.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, command, compact_json, git_commit, machine, run_dir, run_trainings  # noqa: E402
from peers_protocol import QUICK as PEERS_QUICK  # noqa: E402
from peers_protocol import read_run  # noqa: E402

NAME = "reproduce"
GRID_QUICK = ["iterations=4", "eval_interval=2", "env.num_trajectories=4", "evaluator.repeats=1"]
BEGIN, END = "<!-- reproduce:begin -->", "<!-- reproduce:end -->"


@dataclass(frozen=True)
class Check:
    """One headline: how to train its seed 0, where its published per-seed values are, how to read a run."""

    name: str
    label: str
    overrides: tuple[str, ...]
    published: str          # a result file, relative to the repository
    kind: str               # "grid": experiments/seeds.py's file; "peers": experiments/peers_protocol.py's
    algo: str = ""          # the peers' table row

    def published_values(self) -> list[float]:
        data = json.loads((ROOT / self.published).read_text())
        if self.kind == "grid":
            table = data["table"][f"adapted t={data['iterations']}"]
            return [statistics.fmean(tasks) for tasks in table["per_seed_per_task"]]
        return list(data["table"][self.algo]["k1"])

    def rerun_value(self, path: Path) -> float:
        if self.kind == "grid":
            final = json.loads((path / "eval_history.json").read_text())[-1]
            return statistics.fmean(final["normalized_adapted_return"])
        return read_run(path)["final"][1]


CHECKS = (
    Check("grid_tuned", "grid, experiment=tuned (normalized, 3 goals)", ("experiment=tuned",),
          "experiments/results/tuned_seeds.json", "grid"),
    Check("grid_plain_step", "grid, experiment=plain_step (step 8 as written)", ("experiment=plain_step",),
          "experiments/results/plain_step_seeds.json", "grid"),
    Check("grid_paper", "grid, experiment=paper (the paper's values)", ("experiment=paper",),
          "experiments/results/paper_seeds.json", "grid"),
    Check("point_nav_memrl", "2-D navigation, MEMRL, k = 1", ("experiment=point_nav", "algo=memrl"),
          "docs/results/point_nav_peers.json", "peers", "memrl"),
    Check("point_nav_maml_trpo", "2-D navigation, MAML-TRPO, k = 1", ("experiment=point_nav", "algo=maml_trpo"),
          "docs/results/point_nav_peers.json", "peers", "maml_trpo"),
    Check("cheetah_vel_memrl", "HalfCheetah-Vel, MEMRL, k = 1", ("experiment=cheetah_vel", "algo=memrl"),
          "docs/results/cheetah_vel_peers.json", "peers", "memrl"),
    Check("cheetah_vel_maml_trpo", "HalfCheetah-Vel, MAML-TRPO, k = 1", ("experiment=cheetah_vel", "algo=maml_trpo"),
          "docs/results/cheetah_vel_peers.json", "peers", "maml_trpo"),
)


def prediction_interval(xs: list[float]) -> tuple[float, float]:
    """The 95% interval that one more draw falls in: mean ± t_{0.975, n-1} · s · √(1 + 1/n) (n ≥ 2)."""
    from memrl_trl.stats import t975

    n, m = len(xs), statistics.fmean(xs)
    half = t975(n - 1) * statistics.stdev(xs) * math.sqrt(1 + 1 / n)
    return m - half, m + half


def compare(check: Check, rerun: float, quick: bool) -> dict:
    published = check.published_values()
    low, high = prediction_interval(published)
    row = {"check": check.name, "label": check.label, "published_seeds": published,
           "published_mean": statistics.fmean(published), "published_seed0": published[0], "rerun_seed0": rerun,
           "prediction_interval": [low, high]}
    # a --quick rerun is another experiment (tiny sizes): it runs the machinery but says nothing of the figure
    row["within_spread"] = None if quick else bool(low <= rerun <= high)
    return row


def markdown(rows: list[dict], quick: bool) -> str:
    lines = ["| headline | published: mean of n seeds | published seed 0 | rerun seed 0 | 95% interval of one more "
             "seed | within |", "|---|---|---|---|---|---|"]
    for r in rows:
        within = "(quick)" if r["within_spread"] is None else ("yes" if r["within_spread"] else "**no**")
        lo, hi = r["prediction_interval"]
        lines.append(f"| {r['label']} | {r['published_mean']:.3f} (n = {len(r['published_seeds'])}) | "
                     f"{r['published_seed0']:.3f} | {r['rerun_seed0']:.3f} | [{lo:.3f}, {hi:.3f}] | {within} |")
    if quick:
        lines += ["", "A --quick run: tiny sizes, so the rerun column is not the published experiment."]
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", nargs="+", choices=[c.name for c in CHECKS], help="these headlines only")
    p.add_argument("--workers", type=int, default=1, help="training runs in parallel (one torch thread each)")
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test of the script")
    p.add_argument("--fresh", action="store_true", help="retrain even where a run is cached")
    p.add_argument("--out", type=Path, default=None, help="where reproduce.{json,md} go (default docs/results)")
    args = p.parse_args(argv)
    checks = [c for c in CHECKS if not args.only or c.name in args.only]
    name = NAME + ("_quick" if args.quick else "")

    def overrides(c: Check) -> list[str]:
        quick = (GRID_QUICK if c.kind == "grid" else PEERS_QUICK) if args.quick else []
        return [*c.overrides, "seed=0", "progress=false", *quick]

    t0 = time.perf_counter()
    summaries = run_trainings(name, {c.name: overrides(c) for c in checks}, workers=args.workers, fresh=args.fresh)
    rows = [compare(c, c.rerun_value(run_dir(name, c.name)), args.quick) for c in checks]
    wall = time.perf_counter() - t0
    table = markdown(rows, args.quick)
    print(table, flush=True)

    out = args.out or ROOT / "docs" / "results"
    out.mkdir(parents=True, exist_ok=True)
    report = {"command": command(), "commit": git_commit(), "machine": machine(), "wall_time_s": wall,
              "run_wall_time_s": {c.name: summaries[c.name]["wall_time_s"] for c in checks},
              "overrides": {c.name: overrides(c) for c in checks}, "rows": rows}
    (out / f"{name}.json").write_text(compact_json(report) + "\n")
    footer = (f"\n\nRegenerate: `{report['command']}` ({wall / 60:.1f} min with {args.workers} worker(s))  \n"
              f"Commit: {report['commit']}  \nMachine: {report['machine']}\n")
    (out / f"{name}.md").write_text(table + footer)
    if args.out is None and not args.quick:
        readme = ROOT / "docs" / "results" / "README.md"
        text = readme.read_text()
        if BEGIN in text and END in text:
            head, rest = text.split(BEGIN, 1)
            readme.write_text(head + BEGIN + "\n" + table + footer + END + rest.split(END, 1)[1])
    print(f"wrote {out / (name + '.json')} and .md in {wall:.0f} s", flush=True)
    return report


if __name__ == "__main__":
    main()
