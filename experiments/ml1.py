"""Meta-World ML1 reach-v3 over seeds: success rate and undiscounted return of w and θ̃ at t = 0 and t = T.

    python experiments/ml1.py --workers 2      # experiment=ml1_reach on seeds 0-2 (~10-20 min a run)

For each seed, ``python train.py experiment=ml1_reach seed=<s>`` (cached under
``outputs/experiments/ml1_reach/memrl_seed_<s>``). The table reads the run's own first and last evaluations (the
sampled evaluator on the preset's held-out test tasks, ``evaluator.episodes`` episodes each, ``evaluator.repeats``
adaptation draws): the share of episodes that succeed and the undiscounted return, of the meta-policy w and of
θ̃ after the preset's K inner steps, mean [95% CI over seeds, Student t] and per seed. MEMRL only: the preset is
a smoke test of the whole simulator path at a size a 2-core CPU runs, far from Meta-World's own protocol.
Writes ``docs/results/ml1_reach.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, ci95, mean_std, run_dir, run_trainings, write_result  # noqa: E402

NAME = "ml1_reach"
#: (label, key of the evaluation's "mean", whether it is a share in [0, 1])
SCORES = (("success rate, w", "sampled_meta_success", True),
          ("success rate, θ̃", "sampled_adapted_success", True),
          ("undiscounted return, w", "sampled_undiscounted_meta_return", False),
          ("undiscounted return, θ̃", "sampled_undiscounted_adapted_return", False))


def table(histories: dict[str, list[dict]]) -> dict:
    """{"t": [first, last], score label: {"per_seed": [[first, last] per seed], "mean": [..], "ci95": [..]}}."""
    firsts = {tag: h[0] for tag, h in histories.items()}
    lasts = {tag: h[-1] for tag, h in histories.items()}
    ts = {(firsts[t]["iteration"], lasts[t]["iteration"]) for t in histories}
    if len(ts) != 1:
        raise SystemExit(f"the runs were evaluated at different iterations {sorted(ts)}: retrain with --fresh")
    out = {"t": list(ts.pop())}
    for label, key, share in SCORES:
        if key not in lasts[next(iter(lasts))]["mean"]:
            raise SystemExit(f"the evaluations carry no {key!r}: is the env Meta-World (its batches carry success)?")
        per_seed = [[firsts[t]["mean"][key], lasts[t]["mean"][key]] for t in histories]
        bounds = (0.0, 1.0) if share else (-math.inf, math.inf)
        cis = [ci95([s[i] for s in per_seed], *bounds) for i in range(2)]
        out[label] = {"per_seed": per_seed, "mean": [mean_std([s[i] for s in per_seed])[0] for i in range(2)],
                      "ci95": [list(c) for c in cis]}
    return out


def markdown(data: dict, seeds: list[int]) -> str:
    t0, t1 = data["table"]["t"]
    lines = [f"### Meta-World ML1 reach-v3, MEMRL: {len(seeds)} seed(s) (`experiment=ml1_reach`)", "",
             f"Mean [95% CI over seeds, Student t]; per seed in order {seeds}.", "",
             f"| | t = {t0} | t = {t1} | per seed at t = {t1} |", "|---|---|---|---|"]
    for label, _, share in SCORES:
        row = data["table"][label]
        fmt = "{:.2f}" if share else "{:.1f}"
        cells = [f"{fmt.format(m)} [{fmt.format(lo)}, {fmt.format(hi)}]"
                 for m, (lo, hi) in zip(row["mean"], row["ci95"])]
        lines.append(f"| {label} | {cells[0]} | {cells[1]} | {', '.join(fmt.format(s[1]) for s in row['per_seed'])} |")
    walls = data["wall_time_s"]
    lines += ["", f"Training runs took {min(walls):.0f}-{max(walls):.0f} s each (runs may have shared the CPU)."]
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--workers", type=int, default=1, help="training runs in parallel (one process each)")
    p.add_argument("--fresh", action="store_true", help="retrain even if a cached run exists")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results", help="where ml1_reach.{json,md} go")
    p.add_argument("overrides", nargs="*", help="extra train.py overrides for every run")
    args = p.parse_args(argv)
    jobs = {f"memrl_seed_{s}": [f"experiment={NAME}", f"seed={s}", "progress=false", *args.overrides]
            for s in args.seeds}
    summaries = run_trainings(NAME, jobs, workers=args.workers, fresh=args.fresh)
    histories = {tag: json.loads((run_dir(NAME, tag) / "eval_history.json").read_text()) for tag in jobs}
    data = {"seeds": args.seeds, "overrides": jobs, "table": table(histories),
            "wall_time_s": [summaries[t]["wall_time_s"] for t in jobs]}
    write_result(NAME, data, markdown(data, args.seeds), args.out)
    return data


if __name__ == "__main__":
    main()
