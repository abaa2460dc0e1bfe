"""The whole training loop at an older commit against this checkout, interleaved in one run.

Each setting is trained as a user runs it, ``python train.py OVERRIDES``, once with the code of ``--before`` (a
temporary ``git worktree`` of that commit) and once with this checkout's, alternating before, after, before, ...
(``--repeats`` rounds, so that the load of a shared machine hits both alike). The timing of an iteration is the
trainer's own ``time/iter_ms`` metric: from drawing the meta-batch to the training metrics (sampling, the inner
and meta steps; the evaluations and the final outputs are outside it). The first ``--warmup`` iterations of each
run are dropped; the headline is the median over the rest of all runs of a side, as transitions/s, and the
speed-up is the ratio of the two medians. It also says whether both sides ended with the same w, bit for bit
(a change that keeps the floats keeps it).

Settings (one torch thread each):

* ``point_nav``: ``experiment=point_nav`` (the peers' estimator and init) at B = 20 tasks × D = 20 trajectories ×
  H = 100 with K = 2 inner steps (80,000 transitions per iteration), 2 held-out goals of 2 episodes as the
  evaluation.
* ``grid``: the paper's grid (``experiment=paper``, ``tasks=uniform``) at B = 64, D = 100, the direct sampler.

Usage::

    python benchmarks/before_after.py --before f54ca2f^         # both settings, a few minutes on 2 cores
    python benchmarks/before_after.py --before HEAD~3 --settings grid
    python benchmarks/before_after.py --quick --before HEAD     # tiny sizes (the test runs it)

It prints a table and writes ``before_after.json`` and ``before_after.md`` under ``--out`` (default
``benchmarks/results``; ``--quick``: a temporary folder).
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.scaling import commit, run_training, same_w  # noqa: E402

SETTINGS = {
    "point_nav": ["experiment=point_nav", "transitions=null", "inner.steps=2", "tasks.num_eval_tasks=2",
                  "evaluator.episodes=2"],
    "grid": ["experiment=paper", "tasks=uniform", "tasks.num_eval_tasks=3", "algo.meta_batch_size=64",
             "env.num_trajectories=100", "sampler_backend=direct"],
}
QUICK = {"point_nav": ["experiment=point_nav", "transitions=null", "inner.steps=2", "tasks.num_eval_tasks=2",
                       "evaluator.episodes=2", "algo.meta_batch_size=4", "env.num_trajectories=5"]}
COMMON = ["progress=false", "logger=csv", "checkpoint_interval=1000", "num_threads=1"]


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def train(checkout: Path, args: list[str], run: Path) -> dict:
    """One ``python train.py`` of ``checkout``'s code (:func:`~benchmarks.scaling.run_training`'s record)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(checkout)}
    return run_training([sys.executable, str(checkout / "train.py"), *args, f"hydra.run.dir={run}"], run, env,
                        checkout)


def measure(name: str, args: list[str], sides: dict[str, Path], iterations: int, warmup: int, repeats: int,
            work: Path) -> dict:
    args = [*args, *COMMON, f"iterations={iterations}", f"eval_interval={iterations}"]
    runs: dict[str, list[dict]] = {side: [] for side in sides}
    for r in range(repeats):
        for side, checkout in sides.items():
            print(f"{name}: {side} ({r + 1}/{repeats}) ...", flush=True)
            runs[side].append(train(checkout, args, work / f"{name}_{side}_{r}"))
    transitions = runs["after"][0]["transitions_per_iteration"]
    med = {s: statistics.median([x for run in rs for x in run["iteration_ms"][warmup:]]) for s, rs in runs.items()}
    return {
        "overrides": args, "iterations": iterations, "warmup": warmup, "repeats": repeats,
        "transitions_per_iteration": transitions,
        "sides": {s: {"median_iteration_ms": round(med[s], 2), "transitions_per_s": round(transitions * 1000 / med[s]),
                      "run_medians_ms": [round(statistics.median(run["iteration_ms"][warmup:]), 2) for run in rs],
                      "command_wall_s": [run["command_wall_s"] for run in rs],
                      "same_transitions": all(run["transitions_per_iteration"] == transitions for run in rs)}
                  for s, rs in runs.items()},
        "speedup": round(med["before"] / med["after"], 3),
        "same_w": same_w(work / f"{name}_before_0", work / f"{name}_after_0"),
    }


def table(report: dict) -> str:
    lines = ["| setting | side | commit | median iteration (ms) | transitions/s | speed-up | same w |",
             "|---|---|---|---|---|---|---|"]
    for name, row in report["settings"].items():
        for side, s in row["sides"].items():
            extra = (f"{row['speedup']:.2f}×", str(row["same_w"])) if side == "after" else ("", "")
            lines.append(f"| {name} | {side} | {report['commits'][side]} | {s['median_iteration_ms']:.1f} | "
                         f"{s['transitions_per_s'] / 1e6:.3f}M | {' | '.join(extra)} |")
    return "\n".join(lines)


def markdown(report: dict) -> str:
    row = next(iter(report["settings"].values()))
    return "\n".join([
        "# The whole training loop before and after a change",
        "",
        f"Command: `{report['command']}` ({report['machine']}, torch {report['torch']}, one torch thread per run; "
        f"load average {report['loadavg_start'][0]:.1f} at the start, {report['loadavg_end'][0]:.1f} at the end).",
        "",
        table(report),
        "",
        f"Median of the trainer's `time/iter_ms` over the iterations after the first {row['warmup']} of each run, "
        f"pooled over {row['repeats']} runs per side (before and after alternating); speed-up = the before median "
        "over the after median, measured in the same run. \"same w\": both sides' final meta-parameters are "
        "bit-identical. The overrides of each setting are in `before_after.json`.",
        "",
    ])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--before", required=True, help="the older commit (anything `git rev-parse` reads)")
    p.add_argument("--quick", action="store_true", help="point_nav at B = 4, D = 5, 4 iterations (seconds)")
    p.add_argument("--settings", nargs="*", default=None, help=f"a subset of {list(SETTINGS)}")
    p.add_argument("--repeats", type=int, default=None, help="rounds (before, then after); default 3, --quick 1")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/results; --quick: a temp folder)")
    args = p.parse_args(argv)
    unknown = set(args.settings or ()) - set(SETTINGS)
    if unknown:
        p.error(f"unknown setting(s) {sorted(unknown)}: choose from {list(SETTINGS)}")
    try:
        before = _git("rev-parse", "--verify", f"{args.before}^{{commit}}")
    except subprocess.CalledProcessError:
        p.error(f"--before {args.before!r} is not a commit of this repository")
    settings = QUICK if args.quick else {k: SETTINGS[k] for k in (args.settings or SETTINGS)}
    iterations, warmup = (4, 1) if args.quick else (20, 2)
    repeats = args.repeats or (1 if args.quick else 3)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) if args.quick else ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    import platform

    import torch

    report = {"command": "python benchmarks/before_after.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "machine": f"{platform.machine()}, {os.cpu_count()} cores", "torch": torch.__version__,
              "quick": args.quick, "loadavg_start": list(os.getloadavg()), "settings": {}}
    # SIGTERM (a job's time limit, kill) unwinds like Ctrl-C, so the temporary worktree is removed either way
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    with tempfile.TemporaryDirectory() as work:
        old = Path(work) / "before"
        _git("worktree", "add", "--detach", str(old), before)
        try:
            sides = {"before": old, "after": ROOT}
            report["commits"] = {side: commit(path) for side, path in sides.items()}
            for name, overrides in settings.items():
                report["settings"][name] = measure(name, overrides, sides, iterations, warmup, repeats, Path(work))
        finally:
            _git("worktree", "remove", "--force", str(old))
    report["loadavg_end"] = list(os.getloadavg())
    print(table(report))
    from memrl_trl.rundir import compact_json

    (out / "before_after.json").write_text(compact_json(report) + "\n")
    (out / "before_after.md").write_text(markdown(report))
    print(f"wrote {out / 'before_after.json'} and {out / 'before_after.md'}")
    return report


if __name__ == "__main__":
    main()
