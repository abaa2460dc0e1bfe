"""Task-parallel scaling: meta-iterations per second with 1 and 2 processes (``torchrun``), against 2 torch threads
in one process, and the all-reduce cost.

Each setting is trained from the same seed, as a user would run it: ``python train.py ...`` (1 process) and
``torchrun --standalone --nproc_per_node=2 train.py ...`` (2 processes, gloo), alternating 1, 2, 1, 2, ...
(``--repeats`` rounds, so that the load of a shared machine hits both alike); each round also runs one process with
two torch threads (``python train.py ... num_threads=2``, ``OMP_NUM_THREADS=2``), the other way to use both cores.
The timing of an iteration is the trainer's own ``time/iter_ms`` metric, logged by rank 0: from drawing the
meta-batch to the training metrics, i.e. the sampling, the inner solves, the all-reduce of the meta-direction and
rank 0's wait for the slowest process (the t = 0 and final evaluations, on rank 0 alone, are outside it). The first
``--warmup`` iterations of each run are dropped; the median over the rest of all runs of a way of running is the
headline, and each speed-up is the ratio of two medians. The 1- and 2-process runs end with the same w (checked
here, as ``tests/test_distributed.py`` does); the 2-thread runs' w is compared and reported.

Settings:

* ``grid``: the paper's grid (``experiment=paper``) with goals drawn uniformly over its 121 cells
  (``tasks=uniform``), B = 64 tasks, D = 100 trajectories, the direct sampler.
* ``cheetah_vel``: HalfCheetah-Vel at the reduced preset (``experiment=cheetah_vel``: B = 10, D = 10, H = 100),
  with a smaller evaluation (2 velocities, 1 draw, 2 episodes) since only training is timed.
* ``point_nav``: MAML's 2-D navigation at the peers' config (``experiment=point_nav``: B = 20, D = 20, H = 100,
  MEMRL's K inner steps of the peers' estimator), with 2 held-out goals of 2 episodes as the evaluation.

The all-reduce row times ``dist.all_reduce`` of |θ| float64 numbers (what :meth:`memrl_trl.distributed.TaskShard.mean`
sends once per iteration) between 2 gloo processes on this machine, for each setting's policy: with the per-task
compute time it gives the projection to more processes in ``docs/scale_out.md``.

Projection to more processes (a model, not a measurement): with T(N) the iteration time on N processes, write
T(N) = f + s·⌈B/N⌉/B + k·c(N): a part f that every process pays whatever its share (per-step Python and TorchRL
overhead, the metrics), a part s spread over the tasks (simulation, the networks, the estimator), and k collectives
per iteration (3 for MEMRL: the meta-direction, the adaptation metrics, the trainer's metrics), each a ring
all-reduce costing c(N) = 2(N-1)·α + 2(N-1)/N·bytes/β. f and s come from T(1) and T(2) measured here; the latency α
and the bandwidth β from the all-reduces of 1 and 2^20 numbers between 2 gloo processes on this machine (loopback:
a cluster's network has its own α and β, which go into the same formula). The bytes are those of θ in float64, the
only thing that grows with the model: nothing grows with N but the ring's steps.

Usage::

    python benchmarks/scaling.py            # every setting, about 10 minutes on 2 cores
    python benchmarks/scaling.py --settings point_nav   # one setting (writes scaling_point_nav.{json,md})
    python benchmarks/scaling.py --quick    # the grid at B = 4, D = 5, 4 iterations (seconds; the test runs it)

It prints a table and writes ``scaling.json`` and ``scaling.md`` under ``--out`` (default ``benchmarks/results``;
``--quick`` defaults to a temporary directory); a subset of ``--settings`` writes ``scaling_<names>.{json,md}``, so
that the full report is not replaced by a part of it.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SETTINGS = {
    "grid": ["experiment=paper", "tasks=uniform", "tasks.num_eval_tasks=3", "algo.meta_batch_size=64",
             "env.num_trajectories=100", "sampler_backend=direct"],
    "cheetah_vel": ["experiment=cheetah_vel", "transitions=null", "tasks.num_eval_tasks=2", "evaluator.repeats=1",
                    "evaluator.episodes=2"],
    "point_nav": ["experiment=point_nav", "transitions=null", "tasks.num_eval_tasks=2", "evaluator.episodes=2"],
}
QUICK = {"grid": ["experiment=paper", "tasks=uniform", "tasks.num_eval_tasks=3", "algo.meta_batch_size=4",
                  "env.num_trajectories=5", "sampler_backend=direct"]}
COMMON = ["progress=false", "logger=csv", "checkpoint_interval=1000"]
TARGET = {"cheetah_vel": 1.6}


def commit(checkout: Path = ROOT) -> str:
    """The commit of ``checkout``, marked when its tracked files have uncommitted changes ("unknown" outside git)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=checkout, capture_output=True, text=True, check=True).stdout.strip()

    try:
        dirty = git("status", "--porcelain", "--untracked-files=no")
        return git("rev-parse", "--short", "HEAD") + (" (+ uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_training(cmd: list[str], run: Path, env: dict, cwd: Path) -> dict:
    """Run the training command ``cmd`` (whose run dir is ``run``); its per-iteration times (the trainer's
    ``time/iter_ms``), its sampled transitions per iteration and the command's wall time."""
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    with open(run / "metrics" / "scalars" / "time" / "iter_ms.csv") as f:
        iteration_ms = [float(row[1]) for row in csv.reader(f)]
    summary = json.loads((run / "summary.json").read_text())
    return {"iteration_ms": iteration_ms, "command_wall_s": round(wall, 2),
            "transitions_per_iteration": summary["train_transitions"] / summary["iterations"]}


#: how each round uses the cores: label -> (processes, torch threads per process)
MODES = {"1": (1, 1), "2": (2, 1), "1x2": (1, 2)}


def train(args: list[str], run: Path, processes: int, threads: int = 1) -> dict:
    """One training run with ``processes`` × ``threads`` (:func:`run_training`'s record)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    launcher = [sys.executable] if processes == 1 else \
        [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}"]
    cmd = [*launcher, str(ROOT / "train.py"), *args, f"num_threads={threads}", f"hydra.run.dir={run}"]
    return run_training(cmd, run, env, run.parent)


def same_w(a: Path, b: Path) -> bool:
    import torch

    from memrl_trl.checkpoint import load_checkpoint

    wa, wb = (load_checkpoint(r / "checkpoints" / "last.pt")["algo"]["w"] for r in (a, b))
    return all(torch.equal(v, wb[k]) for k, v in wa.items(True, True))


def _allreduce_worker(rank: int, sizes: list[int], repeats: int, port: int, out) -> None:
    import torch
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    medians = {}
    for numel in sizes:
        x = torch.zeros(numel, dtype=torch.float64)
        times = []
        for _ in range(repeats):
            dist.barrier()
            t0 = time.perf_counter()
            dist.all_reduce(x)
            times.append(time.perf_counter() - t0)
        medians[numel] = statistics.median(times)
    if rank == 0:
        out.put(medians)
    dist.destroy_process_group()


def time_allreduce(sizes: list[int], repeats: int = 50) -> dict[int, float]:
    """Median seconds of one all-reduce of each size (float64 numbers) between 2 gloo processes here."""
    import socket

    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_allreduce_worker, args=(r, sizes, repeats, port, out)) for r in range(2)]
    for p in procs:
        p.start()
    value = out.get(timeout=120)
    for p in procs:
        p.join(timeout=60)
    return value


def sizes_of(args: list[str]) -> tuple[int, int]:
    """(|θ|, B) of the run ``args`` describes."""
    from memrl_trl.cli import compose_config
    from memrl_trl.trainer import build

    parts = build(compose_config(*args, "logger=none"))
    try:
        return sum(v.numel() for v in parts.algo.w.values(True, True)), parts.algo.meta_batch_size
    finally:
        parts.close()


def measure(name: str, args: list[str], iterations: int, warmup: int, repeats: int, work: Path) -> dict:
    args = [*args, *COMMON, f"iterations={iterations}", f"eval_interval={iterations}"]
    runs: dict[str, list[dict]] = {mode: [] for mode in MODES}
    for r in range(repeats):
        for mode, (n, threads) in MODES.items():
            print(f"{name}: {n} process{'es' if n > 1 else ''}, {threads} thread{'s' if threads > 1 else ''} "
                  f"({r + 1}/{repeats}) ...", flush=True)
            runs[mode].append(train(args, work / f"{name}_{mode}_{r}", n, threads))
    med = {m: statistics.median([x for run in rs for x in run["iteration_ms"][warmup:]]) for m, rs in runs.items()}
    transitions = runs["1"][0]["transitions_per_iteration"]
    numel, B = sizes_of(args)

    def entry(mode: str) -> dict:
        rs = runs[mode]
        return {"median_iteration_ms": round(med[mode], 2), "iterations_per_s": round(1000 / med[mode], 3),
                "transitions_per_s": round(transitions * 1000 / med[mode]),
                "run_medians_ms": [round(statistics.median(run["iteration_ms"][warmup:]), 2) for run in rs],
                "iteration_ms": [[round(x, 2) for x in run["iteration_ms"]] for run in rs],
                "command_wall_s": [run["command_wall_s"] for run in rs],
                "same_transitions": all(run["transitions_per_iteration"] == transitions for run in rs)}

    row = {
        "overrides": args,
        "iterations": iterations,
        "warmup": warmup,
        "repeats": repeats,
        "meta_batch_size": B,
        "transitions_per_iteration": transitions,
        "processes": {mode: entry(mode) for mode in ("1", "2")},
        # one process, two torch threads: the other way to use both cores (its floats may differ from one
        # thread's where a kernel splits a reduction between the threads, so its w is compared, not required)
        "two_threads": entry("1x2"),
        "speedup": round(med["1"] / med["2"], 3),
        "speedup_two_threads": round(med["1"] / med["1x2"], 3),
        "same_w": all(same_w(work / f"{name}_1_0", work / f"{name}_{m}_{r}") for m in ("1", "2")
                      for r in range(repeats)),
        "same_w_two_threads": all(same_w(work / f"{name}_1_0", work / f"{name}_1x2_{r}") for r in range(repeats)),
        "theta_numel": numel,
        "allreduce_bytes_per_iteration": 8 * numel,
    }
    if name in TARGET:
        row["target_speedup"] = TARGET[name]
        row["target_met"] = row["speedup"] >= TARGET[name]
    return row


#: the collectives of one MEMRL iteration (TaskShard: the meta-direction, the adaptation metrics, the trainer's
#: metrics), and the process counts of the projection
COLLECTIVES = 3
PROJECT_TO = {"grid": [1, 2, 8, 64], "cheetah_vel": [1, 2, 5, 10], "point_nav": [1, 2, 4, 20]}


def project(report: dict) -> dict:
    """T(N) = f + s·⌈B/N⌉/B + k·c(N) for each setting (see the module docstring), from the measured numbers."""
    lat = report["allreduce_ms"]["1"] / 2                                   # one ring step's latency α (ms)
    big = report["allreduce_ms"][str(2**20)]
    beta = (8 * 2**20) / ((big - report["allreduce_ms"]["1"]) / 1000)     # bytes/s: 2(N-1)/N = 1 for N = 2
    model = {"alpha_ms": round(lat, 4), "beta_bytes_per_s": round(beta), "collectives_per_iteration": COLLECTIVES,
             "settings": {}}
    def comm(n: int, nbytes: int) -> float:
        """k ring all-reduces between n processes (ms); the metrics' are a few numbers, counted as θ's."""
        return 0.0 if n == 1 else COLLECTIVES * (2 * (n - 1) * lat + 2 * (n - 1) / n * nbytes / beta * 1000)

    for name, row in report["settings"].items():
        B, nbytes = row["meta_batch_size"], row["allreduce_bytes_per_iteration"]
        t1, t2 = (row["processes"][n]["median_iteration_ms"] for n in ("1", "2"))
        # T(2) - T(1) = s·(⌈B/2⌉/B - 1) + c(2)
        s = (t1 - t2 + comm(2, nbytes)) / (1 - -(-B // 2) / B)
        f = t1 - s
        points = {}
        for n in PROJECT_TO.get(name, [1, 2]):
            if n > B:
                continue
            t = f + s * -(-B // n) / B + comm(n, nbytes)
            points[str(n)] = {"iteration_ms": round(t, 1), "speedup": round(t1 / t, 2),
                              "communication_ms": round(comm(n, nbytes), 2)}
        model["settings"][name] = {"B": B, "f_ms": round(f, 1), "s_ms": round(s, 1), "points": points}
    return model


def table(report: dict) -> str:
    lines = ["| setting | processes × threads | median iteration (ms) | iterations/s | transitions/s | speed-up | "
             "same w | all-reduce of θ |", "|---|---|---|---|---|---|---|---|"]
    for name, row in report["settings"].items():
        for label, p, speedup, same in (("1 × 1", row["processes"]["1"], None, None),
                                        ("2 × 1", row["processes"]["2"], row["speedup"], row["same_w"]),
                                        ("1 × 2", row["two_threads"], row["speedup_two_threads"],
                                         row["same_w_two_threads"])):
            target = f" (target {row['target_speedup']}×)" if "target_speedup" in row and label == "2 × 1" else ""
            reduce = (f"{row['theta_numel']} numbers, {row['allreduce_bytes_per_iteration'] / 1024:.0f} KiB, "
                      f"{row['allreduce_ms']:.3f} ms") if label == "2 × 1" else ""
            lines.append(f"| {name} | {label} | {p['median_iteration_ms']:.1f} | {p['iterations_per_s']:.2f} | "
                         f"{p['transitions_per_s'] / 1e6:.3f}M | "
                         f"{'' if speedup is None else f'{speedup:.2f}×{target}'} | "
                         f"{'' if same is None else same} | {reduce} |")
    return "\n".join(lines)


def markdown(report: dict) -> str:
    return "\n".join([
        "# Task-parallel scaling: 1 against 2 processes, and 2 threads in one process",
        "",
        f"Command: `{report['command']}` (commit {report['commit']}, {report['machine']}, torch "
        f"{report['torch']}, one torch thread per process, two in the 1 × 2 rows).",
        "",
        table(report),
        "",
        "Median of rank 0's `time/iter_ms` over the iterations after the first "
        f"{next(iter(report['settings'].values()))['warmup']} of each run, pooled over "
        f"{next(iter(report['settings'].values()))['repeats']} runs per way of running (1 process, 2 processes, 1 "
        "process with 2 threads, in turn); speed-up = the 1 × 1 median over this row's, measured in the same run. "
        "\"same w\": the runs' final meta-parameters are bit-identical to 1 × 1's. The all-reduce column is one "
        "all-reduce of θ in float64 between 2 gloo processes here. Overrides of each setting are in `scaling.json`.",
        "",
        "All-reduce of n float64 numbers between 2 gloo processes on this machine (median of 50):",
        "",
        "| n | ms |",
        "|---|---|",
        *(f"| {n} | {ms:.3f} |" for n, ms in report["allreduce_ms"].items()),
        "",
        "Projection (a model fitted to the two measurements, not a measurement; see the script's docstring): "
        f"α = {report['projection']['alpha_ms']:.3f} ms, β = {report['projection']['beta_bytes_per_s'] / 1e9:.2f} "
        f"GB/s (this machine's loopback), {report['projection']['collectives_per_iteration']} all-reduces per "
        "iteration.",
        "",
        "| setting | B | f (ms) | s (ms) | processes | iteration (ms) | speed-up | communication (ms) |",
        "|---|---|---|---|---|---|---|---|",
        *(f"| {name} | {m['B']} | {m['f_ms']:.0f} | {m['s_ms']:.0f} | {n} | {p['iteration_ms']:.0f} | "
          f"{p['speedup']:.2f}× | {p['communication_ms']:.2f} |"
          for name, m in report["projection"]["settings"].items() for n, p in m["points"].items()),
        "",
    ])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="the grid at B = 4, D = 5, 4 iterations (seconds)")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/results; --quick: a temp folder)")
    p.add_argument("--settings", nargs="*", default=None, help=f"a subset of {list(SETTINGS)}")
    p.add_argument("--repeats", type=int, default=None,
                   help="rounds of runs (1 process, 2 processes, 2 threads); default 2, --quick 1")
    args = p.parse_args(argv)
    unknown = set(args.settings or ()) - set(SETTINGS)
    if unknown:
        p.error(f"unknown setting(s) {sorted(unknown)}: choose from {list(SETTINGS)}")
    settings = QUICK if args.quick else {k: SETTINGS[k] for k in (args.settings or SETTINGS)}
    stem = "scaling" if args.quick or not args.settings or set(args.settings) == set(SETTINGS) else \
        "scaling_" + "_".join(settings)
    iterations, warmup = (4, 1) if args.quick else (12, 2)
    repeats = args.repeats or (1 if args.quick else 2)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) if args.quick else ROOT / "benchmarks" / "results"
    out.mkdir(parents=True, exist_ok=True)
    import torch

    report = {
        "command": "python benchmarks/scaling.py" + (" --quick" if args.quick else "") +
                   (f" --settings {' '.join(args.settings)}" if args.settings else "") +
                   (f" --repeats {args.repeats}" if args.repeats else ""),
        "commit": commit(),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "torch": torch.__version__,
        "quick": args.quick,
        "settings": {},
    }
    with tempfile.TemporaryDirectory() as work:
        for name, overrides in settings.items():
            report["settings"][name] = measure(name, overrides, iterations, warmup, repeats, Path(work))
    # one all-reduce of each setting's θ, and of 1 and 2^20 numbers (the latency and the bandwidth here)
    sizes = sorted({1, 2**20, *(row["theta_numel"] for row in report["settings"].values())})
    times = time_allreduce(sizes)
    report["allreduce_ms"] = {str(n): round(1000 * t, 4) for n, t in times.items()}
    for row in report["settings"].values():
        row["allreduce_ms"] = report["allreduce_ms"][str(row["theta_numel"])]
    report["projection"] = project(report)
    print(table(report))
    from memrl_trl.rundir import compact_json

    (out / f"{stem}.json").write_text(compact_json(report) + "\n")
    (out / f"{stem}.md").write_text(markdown(report))
    print(f"wrote {out / f'{stem}.json'} and {out / f'{stem}.md'}")
    return report


if __name__ == "__main__":
    main()
