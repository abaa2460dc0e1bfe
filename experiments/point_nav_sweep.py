"""The sweep that sets MEMRL's K, β, λ and meta step on 2-D navigation (``experiment=point_nav``), scored on
validation goals, never on the held-out goals of the headline.

    python experiments/point_nav_sweep.py --workers 2
    python experiments/point_nav_sweep.py --quick --out /tmp/sw     # a smoke test (< 1 min)

Every setting trains once (seed 100, not one of the headline's seeds 0-2) at the preset's full budget (6.8M
sampled transitions) and is scored by the undiscounted return after one adaptation step on 20 episodes on 40
validation goals drawn from the training distribution with ``tasks.split_seed=1`` (the headline's 100 held-out
goals come from ``split_seed=0``; neither set is ever trained on). The best setting by that score goes into
``conf/per_algo/point_nav/memrl.yaml`` and ``conf/per_algo_inner/point_nav/peers/memrl.yaml``.

Writes ``<out>/point_nav_sweep.{json,md}`` (default ``docs/results``); runs live in
``outputs/experiments/point_nav_sweep[_quick]/``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, command, git_commit, machine, run_dir, run_trainings  # noqa: E402
from peers_protocol import QUICK, read_run  # noqa: E402

#: (K, β, λ, Adam's learning rate α): a first round around the settings the issue measured (K = 2, β = 0.3, λ = 1,
#: 3e-3), then a second round around the first round's best (K = 2, β = 0.2, λ = 2)
GRID = [(2, 0.2, 1.0, 0.003), (2, 0.3, 1.0, 0.003), (2, 0.1, 1.0, 0.003), (3, 0.2, 1.0, 0.003),
        (2, 0.2, 0.5, 0.003), (2, 0.2, 2.0, 0.003), (2, 0.2, 1.0, 0.01),
        (2, 0.2, 4.0, 0.003), (2, 0.25, 2.0, 0.003), (2, 0.15, 2.0, 0.003), (2, 0.2, 2.0, 0.005)]
VALIDATION = ["tasks.split_seed=1", "tasks.num_eval_tasks=40", "seed=100"]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    name = "point_nav_sweep" + ("_quick" if args.quick else "")
    grid = GRID[:2] if args.quick else GRID
    jobs = {f"K{K}_beta{b}_lam{lam}_alpha{a}": ["experiment=point_nav", "algo=memrl", f"inner.steps={K}",
                                                 f"inner.beta={b}", f"algo.lam={lam}", f"algo.alpha={a}",
                                                 *VALIDATION, *(QUICK if args.quick else [])]
            for K, b, lam, a in grid}
    run_trainings(name, jobs, workers=args.workers)
    rows, data = [], {}
    for (K, b, lam, a), tag in zip(grid, jobs):
        r = read_run(run_dir(name, tag))
        data[tag] = {"K": K, "beta": b, "lam": lam, "alpha": a, "k1": r["final"][1], "kK": r["final"][K],
                     "k0": r["final"][0], "wall_time_s": r["wall_time_s"]}
        rows.append((r["final"][1], f"| {K} | {b} | {lam} | {a} | {r['final'][0]:.2f} | **{r['final'][1]:.2f}** | "
                                    f"{r['final'][K]:.2f} | {r['wall_time_s']:.0f} |"))
    best = max(data, key=lambda t: data[t]["k1"])
    md = ("| K | β | λ | Adam α | k = 0 | **k = 1** | k = K | wall s |\n|---|---|---|---|---|---|---|---|\n"
          + "\n".join(row for _, row in sorted(rows, reverse=True))
          + f"\n\nBest by the validation k = 1 score: `{best}`.\n")
    out = args.out or (Path(tempfile.mkdtemp()) if args.quick else ROOT / "docs" / "results")
    out.mkdir(parents=True, exist_ok=True)
    report = {"command": command(), "commit": git_commit(), "machine": machine(), "best": best, "runs": data}
    (out / f"{name}.json").write_text(json.dumps(report, indent=2))
    (out / f"{name}_table.md").write_text(md)          # docs/results/point_nav_sweep.md quotes it
    print(md)
    return report


if __name__ == "__main__":
    main()
