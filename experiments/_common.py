"""Shared plumbing of the experiment scripts: run trainings (cached, optionally in parallel), collect numbers.

Every run goes through :func:`memrl_trl.trainer.train` with a config composed from ``conf/`` exactly as
``python train.py OVERRIDES`` would, into ``outputs/experiments/<name>/<tag>``. A run whose ``summary.json``
exists (with the requested number of iterations) is not trained again, so a script that was interrupted
picks up where it stopped; delete the folder (or pass ``--fresh``) to retrain.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Tests point these elsewhere (MEMRL_RESULTS_DIR, MEMRL_RUNS_DIR): a smoke run leaves the committed results alone.
RESULTS = Path(os.environ.get("MEMRL_RESULTS_DIR", ROOT / "experiments" / "results"))
RUNS = Path(os.environ.get("MEMRL_RUNS_DIR", ROOT / "outputs" / "experiments"))

# t-quantiles for a two-sided 95% interval with n - 1 degrees of freedom (n = 2..10)
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def t95(df: int) -> float:
    """The two-sided 95% Student-t quantile for ``df`` degrees of freedom (the normal's 1.96 beyond 9)."""
    return _T95.get(df, 1.96)


def _single_thread() -> None:
    # One thread per process: on a small shared machine, torch's default intra-op threads oversubscribe the
    # cores and make these tiny batches many times slower (measured ~13x on the 2-core dev machine).
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def compose(overrides: list[str]):
    """The run config of ``python train.py *overrides`` (:func:`memrl_trl.compose_config`)."""
    from memrl_trl import compose_config

    return compose_config(*overrides)


def _train_one(args: tuple[list[str], str]) -> dict:
    overrides, out = args
    _single_thread()
    import logging

    logging.basicConfig(level=logging.WARNING)
    from memrl_trl.trainer import train

    cfg = compose(overrides)
    return train(cfg, out)


def apply_transition_budget(cfg) -> int:
    """The run's iterations: its own, or those its budget of sampled transitions gives its algorithm."""
    from memrl_trl.build import apply_transition_budget as apply

    return int(apply(cfg).iterations)


def run_trainings(name: str, jobs: dict[str, list[str]], workers: int = 1, fresh: bool = False) -> dict[str, dict]:
    """Train every ``tag -> overrides`` job (cached by run dir) and return ``tag -> summary``."""
    base = RUNS / name
    todo, summaries = [], {}
    for tag, overrides in jobs.items():
        out = base / tag
        summary_file = out / "summary.json"
        iterations = apply_transition_budget(compose(overrides))
        if fresh and out.exists():
            import shutil

            shutil.rmtree(out)
        if summary_file.exists() and json.loads(summary_file.read_text())["iterations"] == iterations:
            summaries[tag] = json.loads(summary_file.read_text())
            continue
        if (out / "checkpoints").exists() and not summary_file.exists():
            pass   # interrupted: train() resumes from the checkpoint
        todo.append((tag, overrides, str(out)))
    t0 = time.perf_counter()
    if todo:
        print(f"[{name}] training {len(todo)} run(s) with {workers} worker(s) "
              f"({len(summaries)} cached in {base})", flush=True)
    if workers > 1 and len(todo) > 1:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            for (tag, _, _), summary in zip(todo, pool.map(_train_one, [(o, d) for _, o, d in todo])):
                summaries[tag] = summary
                print(f"  {tag}: {_headline(summary)}", flush=True)
    else:
        for tag, overrides, out in todo:
            summaries[tag] = _train_one((overrides, out))
            print(f"  {tag}: {_headline(summaries[tag])} ({summaries[tag]['wall_time_s']:.0f} s)", flush=True)
    if todo:
        print(f"[{name}] done in {time.perf_counter() - t0:.0f} s", flush=True)
    return {tag: summaries[tag] for tag in jobs}


def run_dir(name: str, tag: str) -> Path:
    return RUNS / name / tag


def mean_std(xs: list[float]) -> tuple[float, float]:
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def _headline(summary: dict) -> str:
    """The run's headline mean (summaries from before evaluators were configurable: the exact one)."""
    key = summary.get("headline_metric", "normalized_adapted_return_mean")
    return f"{key} {summary[key]:.3f}"


def ci95(xs: list[float], low: float = 0.0, high: float = 1.0) -> tuple[float, float]:
    """Student-t 95% confidence interval of the mean over seeds, clipped to [low, high] (normalized returns)."""
    m, s = mean_std(xs)
    n = len(xs)
    if n < 2:
        return m, m
    half = t95(n - 1) * s / math.sqrt(n)
    return max(low, m - half), min(high, m + half)


def fmt(m: float, s: float) -> str:
    return f"{m:.3f} ± {s:.3f}"


def machine() -> str:
    """A one-line description of the machine, for the result files."""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown CPU"
    import torch

    return (f"{cpu}, {os.cpu_count()} cores (shared with other jobs), {platform.system()}, "
            f"python {platform.python_version()}, torch {torch.__version__}, 1 torch thread per run")


def git_commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.strip()
        # the result folders do not count: a script writes its figures there before its record
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                ":!experiments/results", ":!docs/results", ":!benchmarks/results"], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
        return sha + (" (+ uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def command() -> str:
    return "python " + " ".join([str(Path(sys.argv[0]).relative_to(ROOT)) if Path(sys.argv[0]).is_absolute()
                                 and ROOT in Path(sys.argv[0]).parents else sys.argv[0], *sys.argv[1:]])


def compact_json(obj) -> str:
    """:func:`memrl_trl.rundir.compact_json`, imported late: importing memrl_trl loads torch, whose threads
    :func:`_single_thread` sets first."""
    from memrl_trl.rundir import compact_json as dump

    return dump(obj)


def write_result(stem: str, data: dict, markdown: str, out: Path | None = None) -> None:
    """``<out>/<stem>.{json,md}`` with the command, commit and machine (``out``: default :data:`RESULTS`)."""
    out = RESULTS if out is None else out
    out.mkdir(parents=True, exist_ok=True)
    data = {"command": command(), "commit": git_commit(), "machine": machine(), **data}
    (out / f"{stem}.json").write_text(compact_json(data) + "\n")
    footer = (f"\n\nRegenerate: `{data['command']}`  \nCommit: {data['commit']}  \nMachine: {data['machine']}\n")
    (out / f"{stem}.md").write_text(markdown.rstrip() + footer)
    print(markdown)
    print(f"wrote {out / (stem + '.json')} and .md", flush=True)
