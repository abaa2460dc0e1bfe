"""The sweep that sets MEMRL's K, β, λ and meta step on 2-D navigation (``experiment=point_nav``), scored on
validation goals, never on the held-out goals of the headline.

    python experiments/point_nav_sweep.py --workers 2
    python experiments/point_nav_sweep.py --quick --out /tmp/sw     # a smoke test (< 1 min)

Every setting trains with seed 100 (not one of the headline's seeds 0-2), and the last round's candidates
(``CONFIRM``) also with seeds 101 and 102, at the preset's full budget (6.8M sampled transitions). Each run is
scored by the undiscounted return after one adaptation step on 20 episodes on 40 validation goals drawn from the
training distribution with ``tasks.split_seed=1`` (the headline's 100 held-out goals come from ``split_seed=0``;
neither set is ever trained on), and each setting by its mean over seeds. The best of the settings with the most
seeds goes into ``conf/per_algo/point_nav/memrl.yaml`` and ``conf/per_algo/point_nav/peers_memrl.yaml``.

Writes ``<out>/point_nav_sweep.json`` and ``point_nav_sweep_table.md`` (default ``docs/results``); runs live in
``outputs/experiments/point_nav_sweep[_quick]/``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, command, compact_json, git_commit, machine, run_dir, run_trainings  # noqa: E402
from peers_protocol import QUICK, read_run  # noqa: E402

#: (K, β, λ, Adam's learning rate α): a first round around the settings the issue measured (K = 2, β = 0.3, λ = 1,
#: 3e-3), then a second round around the first round's best (K = 2, β = 0.2, λ = 2)
GRID = [(2, 0.2, 1.0, 0.003), (2, 0.3, 1.0, 0.003), (2, 0.1, 1.0, 0.003), (3, 0.2, 1.0, 0.003),
        (2, 0.2, 0.5, 0.003), (2, 0.2, 2.0, 0.003), (2, 0.2, 1.0, 0.01),
        (2, 0.2, 4.0, 0.003), (2, 0.25, 2.0, 0.003), (2, 0.15, 2.0, 0.003), (2, 0.2, 2.0, 0.005),
        (2, 0.25, 2.0, 0.005)]
#: the training seed of every setting, and the extra seeds of the settings that the last round confirms: one
#: seed's score spreads by about 1 between seeds, more than the settings differ
SEED, CONFIRM_SEEDS = 100, (101, 102)
CONFIRM = [(2, 0.2, 2.0, 0.005), (2, 0.25, 2.0, 0.003), (2, 0.2, 4.0, 0.003), (2, 0.25, 2.0, 0.005)]
VALIDATION = ["tasks.split_seed=1", "tasks.num_eval_tasks=40"]


def _tag(setting, seed: int) -> str:
    K, b, lam, a = setting
    return f"K{K}_beta{b}_lam{lam}_alpha{a}" + ("" if seed == SEED else f"_seed{seed}")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    name = "point_nav_sweep" + ("_quick" if args.quick else "")
    grid = GRID[:2] if args.quick else GRID
    seeds = {setting: (SEED, *(CONFIRM_SEEDS if setting in CONFIRM and not args.quick else ())) for setting in grid}
    jobs = {_tag(setting, seed): ["experiment=point_nav", "algo=memrl", f"inner.steps={setting[0]}",
                                  f"inner.beta={setting[1]}", f"algo.lam={setting[2]}", f"algo.alpha={setting[3]}",
                                  f"seed={seed}", *VALIDATION, *(QUICK if args.quick else [])]
            for setting in grid for seed in seeds[setting]}
    run_trainings(name, jobs, workers=args.workers)
    rows, data = [], {}
    for setting in grid:
        K, b, lam, a = setting
        runs = [read_run(run_dir(name, _tag(setting, seed))) for seed in seeds[setting]]
        k0, k1, kK = (statistics.fmean(r["final"][k] for r in runs) for k in (0, 1, K))
        data[_tag(setting, SEED)] = {"K": K, "beta": b, "lam": lam, "alpha": a, "seeds": list(seeds[setting]),
                                     "k1_per_seed": [r["final"][1] for r in runs], "k1": k1, "kK": kK, "k0": k0,
                                     "wall_time_s": statistics.median(r["wall_time_s"] for r in runs)}
        per_seed = ", ".join(f"{r['final'][1]:.2f}" for r in runs)
        wall = data[_tag(setting, SEED)]["wall_time_s"]
        rows.append(((len(runs), k1), f"| {K} | {b} | {lam} | {a} | {len(runs)} | {k0:.2f} | **{k1:.2f}** "
                                      f"({per_seed}) | {kK:.2f} | {wall:.0f} |"))
    most = max(len(v) for v in seeds.values())
    best = max((t for t in data if len(data[t]["seeds"]) == most), key=lambda t: data[t]["k1"])
    md = ("| K | β | λ | Adam α | seeds | k = 0 | **k = 1** (per seed) | k = K | wall s |\n"
          "|---|---|---|---|---|---|---|---|---|\n"
          + "\n".join(row for _, row in sorted(rows, reverse=True))
          + f"\n\nBest by the mean validation k = 1 score among the settings with {most} seed(s): `{best}`.\n")
    out = args.out or (Path(tempfile.mkdtemp()) if args.quick else ROOT / "docs" / "results")
    out.mkdir(parents=True, exist_ok=True)
    report = {"command": command(), "commit": git_commit(), "machine": machine(), "best": best, "runs": data}
    (out / f"{name}.json").write_text(compact_json(report) + "\n")
    (out / f"{name}_table.md").write_text(md)          # docs/results/point_nav_sweep.md quotes it
    print(md)
    return report


if __name__ == "__main__":
    main()
