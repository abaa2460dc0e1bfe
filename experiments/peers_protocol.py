"""MEMRL against MAML-TRPO under the peers' protocol (pytorch-maml-rl's), on one preset: the k = 1 table.

    python experiments/peers_protocol.py --preset point_nav --workers 2      # MAML-TRPO and MEMRL, seeds 0-2
    python experiments/peers_protocol.py --preset cheetah_vel --workers 2
    python experiments/peers_protocol.py --preset point_nav --quick --out /tmp/pp   # a smoke test (< 1 min)

Protocol (the preset's config holds all of it, see ``conf/experiment/<preset>.yaml``):

1. Training: ``python train.py experiment=<preset> algo=<a> seed=<s>`` for every algorithm and seed. Every run
   samples the same number of training transitions (the preset's ``transitions``): the trainer sets each
   algorithm's iterations from the batches one of its meta-iterations draws.
2. Evaluation: the trainer's sampled evaluator on the preset's held-out tasks, one adaptation draw per task on
   ``evaluator.episodes`` fresh episodes per inner step; the headline is the undiscounted return after ONE
   adaptation step (k = 1), whatever the method's own K, and the method's own K is a second column. The random
   init of the same policy adapted the same way (the trainer's evaluation at iteration 0) is the reference row.
3. Aggregation: the mean over seeds of each seed's mean over tasks, with a Student-t 95% interval over seeds;
   the wall time and the sampled training transitions per second of each run.

Writes ``<out>/<preset>_peers.{json,png}`` and the table as ``<out>/<preset>_peers_table.md`` (``--out``,
default ``docs/results``; docs/results/point_nav.md and cheetah_vel_peers.md quote it). Runs live in
``outputs/experiments/<preset>_peers[_quick]/<algo>_seed_<s>`` and are reused when the script runs again.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, ci95, command, compact_json, git_commit, machine, run_dir, run_trainings  # noqa: E402

#: the peers' published figures this script's table is read against (measured with pytorch-maml-rl here)
PEERS = {"point_nav": ("pytorch-maml-rl's MAML-TRPO, 85 meta-batches (6.8M transitions), k = 1", -15.8)}
QUICK = ["transitions=null", "iterations=2", "eval_interval=1", "algo.meta_batch_size=2", "env.num_trajectories=2",
         "env.horizon=10", "tasks.num_eval_tasks=2", "evaluator.episodes=2"]
METRIC = "sampled_undiscounted_return"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="point_nav", help="experiment=<preset> (default point_nav)")
    p.add_argument("--algos", nargs="+", default=["maml_trpo", "memrl"], help="algo=<a> options to compare")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--workers", type=int, default=1, help="training runs in parallel (one torch thread each)")
    p.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test of the script")
    p.add_argument("--out", type=Path, default=None, help="where the .json/.md/.png go (default docs/results)")
    p.add_argument("overrides", nargs="*", help="extra Hydra overrides for every run")
    return p.parse_args(argv)


def _curve_means(entry: dict) -> dict[int, float]:
    """k -> the mean over tasks of the undiscounted return after k inner steps, for one evaluation."""
    curve = entry["curve"]
    return {int(k): statistics.fmean(v) for k, v in zip(curve["k"], curve[METRIC])}


def read_run(path: Path) -> dict:
    """One run's numbers: the random init's and the trained w's curves (k -> return), its learning curve at k = 1,
    its own K, wall time, sampled transitions and transitions/s."""
    history = json.loads((path / "eval_history.json").read_text())
    summary = json.loads((path / "summary.json").read_text())
    per_iteration = summary["train_transitions"] / max(summary["iterations"], 1)
    return {
        "initial": _curve_means(history[0]),
        "final": _curve_means(history[-1]),
        "K": max(history[-1]["curve"]["k"]),
        "learning_curve": [(e["iteration"] * per_iteration, _curve_means(e).get(1)) for e in history],
        "iterations": summary["iterations"],
        "wall_time_s": summary["wall_time_s"],
        "train_transitions": summary["train_transitions"],
        "train_transitions_per_s": summary["train_transitions_per_s"],
    }


def _cell(xs: list[float]) -> str:
    m = statistics.fmean(xs)
    lo, hi = ci95(xs, low=-float("inf"), high=float("inf"))
    return f"{m:.2f} [{lo:.2f}, {hi:.2f}]" if len(xs) > 1 else f"{m:.2f}"


def table(preset: str, runs: dict[str, list[dict]]) -> tuple[str, dict]:
    rows, data = [], {}
    header = ("| method | k = 0 | **k = 1** | own K | k = K | iterations | transitions | wall s | transitions/s |\n"
              "|---|---|---|---|---|---|---|---|---|")
    for algo, seeds in runs.items():
        K = seeds[0]["K"]
        for label, key in ((algo, "final"), (f"random init, adapted as {algo}", "initial")):
            at = {k: [r[key][k] for r in seeds] for k in (0, 1, K)}
            trained = key == "final"
            rows.append(f"| {label} | {_cell(at[0])} | **{_cell(at[1])}** | {K} | {_cell(at[K])} | "
                        + (f"{seeds[0]['iterations']} | {seeds[0]['train_transitions']:,} | "
                           f"{statistics.median(r['wall_time_s'] for r in seeds):.0f} | "
                           f"{statistics.median(r['train_transitions_per_s'] for r in seeds):,.0f} |"
                           if trained else "| | | |"))
            data[label] = {f"k{k}": v for k, v in at.items()} | {"K": K}
    if preset in PEERS:
        name, value = PEERS[preset]
        rows.append(f"| {name} | | **{value}** | 1 | | | | | |")
    return header + "\n" + "\n".join(rows), data


def figure(preset: str, runs: dict[str, list[dict]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for zoom, ax in zip((False, True), axes):
        for algo, seeds in runs.items():
            points = list(zip(*[r["learning_curve"] for r in seeds]))
            x = [p[0][0] / 1e6 for p in points]
            y = [statistics.fmean(q[1] for q in p) for p in points]
            if zoom:      # from the second evaluation on: the end of training, where the methods differ
                x, y = x[1:], y[1:]
            ax.plot(x, y, marker="o", label=algo)
        if preset in PEERS:
            ax.axhline(PEERS[preset][1], color="grey", ls="--", label="pytorch-maml-rl MAML-TRPO")
        ax.set_xlabel("sampled training transitions (millions)")
        ax.set_ylabel("undiscounted return after 1 step (held out)")
        ax.set_title(f"{preset}: mean over {len(next(iter(runs.values())))} seeds" + (" (from the 2nd evaluation)"
                                                                                     if zoom else ""))
        ax.grid(True, lw=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    args = parse_args(argv)
    name = f"{args.preset}_peers" + ("_quick" if args.quick else "")
    extra = [*(QUICK if args.quick else []), *args.overrides]
    jobs = {f"{a}_seed_{s}": [f"experiment={args.preset}", f"algo={a}", f"seed={s}", *extra]
            for a in args.algos for s in args.seeds}
    run_trainings(name, jobs, workers=args.workers)
    runs = {a: [read_run(run_dir(name, f"{a}_seed_{s}")) for s in args.seeds] for a in args.algos}
    out = args.out or (Path(tempfile.mkdtemp()) if args.quick else ROOT / "docs" / "results")
    out.mkdir(parents=True, exist_ok=True)
    stem = args.preset + "_peers" + ("_quick" if args.quick else "")
    md, data = table(args.preset, runs)
    figure(args.preset, runs, out / f"{stem}.png")
    report = {"command": command(), "commit": git_commit(), "machine": machine(), "seeds": args.seeds,
              "table": data, "runs": runs}
    (out / f"{stem}.json").write_text(compact_json(report) + "\n")
    (out / f"{stem}_table.md").write_text(md + "\n")
    print(md)
    print(f"wrote {out / stem}.json, {stem}_table.md and {stem}.png", flush=True)
    return report


if __name__ == "__main__":
    main()
