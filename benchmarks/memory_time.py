"""Peak memory and wall time of one meta-iteration, per algorithm, hidden width and number of inner steps K.

The paper's claim is that MEMRL needs no second-order information, so its memory stays O(d) as K grows while
MAML's grows with every inner step it differentiates through. This measures it on the project's own pipeline
(the grid env of the paper with B=2 tasks, D=10 trajectories, H=20; the 2-hidden-layer policy; a TorchRL
collector; the paper's estimator), one ``algo.step(sampler)`` per measurement:

* every measurement runs in a fresh process (forked from a server that has only imported the libraries, so
  nothing allocated by an earlier measurement is reused);
* memory on CPU: the process builds the env, policy, algorithm and sampler, draws one warm-up batch, then
  records its resident set (VmRSS) as the idle baseline, resets the kernel's peak-RSS counter
  (``/proc/self/clear_refs``) and runs one meta-iteration; the peak is VmHWM minus that baseline. glibc's
  mmap threshold is pinned (``MALLOC_MMAP_THRESHOLD_``) so that large tensors come from and go back to the OS
  and RSS follows the live tensors. On GPU: ``torch.cuda.max_memory_allocated`` above ``memory_allocated``;
* time: the median wall time of ``repeats`` further meta-iterations in the same process (the first, measured
  for memory, includes one-time allocations and is not timed).

Usage::

    python benchmarks/memory_time.py                 # the full grid (widths 64..4096, K 1..16), ~25 min on 2 cores
    python benchmarks/memory_time.py --quick         # a tiny grid, about a minute
    python benchmarks/memory_time.py --device cuda   # GPU memory via torch.cuda.max_memory_allocated

It prints a table and writes ``memory_time.json`` and ``memory_time.png`` (memory vs K and time vs K, one line
per algorithm, one column per width) under ``--out`` (default ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ALGOS = ("memrl", "maml", "fomaml", "reptile", "multitask")
WIDTHS = (64, 256, 1024, 4096)
STEPS = (1, 2, 4, 8, 16)
PAPER_GOALS = [[4, 4], [-4, 3], [2, -4]]
#: large tensors always come from mmap and are returned on free, so RSS tracks live memory
MMAP_THRESHOLD = 128 * 1024


def _proc_status_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not found in /proc/self/status")


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")   # resets VmHWM to the current RSS (Linux >= 4.0)
        return True
    except OSError:
        return False


def _make_algo(name: str, policy, K: int):
    from memrl_trl.adaptation import ProximalAscent
    from memrl_trl.meta import FOMAML, MAML, MEMRL, MultiTask, Reptile

    inner = ProximalAscent(steps=K, beta=0.02)
    # the defaults of conf/algo/*.yaml (the paper's setting for MEMRL)
    if name == "memrl":
        return MEMRL(policy, inner, lam=2.0, alpha=0.1, meta_batch_size=2)
    if name == "maml":
        return MAML(policy, inner, alpha=0.1, meta_batch_size=2)
    if name == "fomaml":
        return FOMAML(policy, inner, alpha=0.1, meta_batch_size=2)
    if name == "reptile":
        return Reptile(policy, inner, epsilon=0.2, meta_batch_size=2)
    if name == "multitask":
        return MultiTask(policy, inner, alpha=0.1, meta_batch_size=2)
    raise ValueError(f"unknown algorithm {name!r}; choose from {ALGOS}.")


def measure(spec: dict) -> dict:
    """One measurement (run in a fresh process): peak memory of the first meta-iteration, then timings."""
    import gc

    import torch

    from memrl_trl.adaptation import TrajectorySampler
    from memrl_trl.envs import GridNavigationEnv
    from memrl_trl.modules import make_policy

    torch.set_num_threads(spec["threads"])
    torch.manual_seed(0)
    device = torch.device(spec["device"])
    B = 2
    env = GridNavigationEnv(num_tasks=B, num_trajectories=spec["trajectories"], horizon=spec["horizon"],
                            device=device, seed=0)
    policy = make_policy(hidden=spec["width"], depth=2, seed=0).to(device)
    algo = _make_algo(spec["algo"], policy, spec["K"])
    sampler = TrajectorySampler(env, policy)
    sampler.set_tasks(torch.tensor(PAPER_GOALS[:B]))
    sampler.sample()                                   # warm-up batch: the collector's buffers exist now
    initial = algo.state_dict()
    gc.collect()
    out = dict(spec)
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        base = torch.cuda.memory_allocated()
        t0 = time.perf_counter()
        algo.step(sampler)
        torch.cuda.synchronize()
        out["first_s"] = time.perf_counter() - t0
        out["peak_mb"] = (torch.cuda.max_memory_allocated() - base) / 2**20
        out["idle_mb"] = base / 2**20
    else:
        base = _proc_status_kb("VmRSS")
        out["peak_reset"] = _reset_peak_rss()
        if not out["peak_reset"]:
            base = max(base, _proc_status_kb("VmHWM"))
        t0 = time.perf_counter()
        algo.step(sampler)
        out["first_s"] = time.perf_counter() - t0
        out["peak_mb"] = (_proc_status_kb("VmHWM") - base) / 1024
        out["idle_mb"] = base / 1024
    # Every timed iteration starts again from the initial w: a meta-step can leave w anywhere (MAML's
    # meta-gradient explodes at large widths), and a saturated policy changes the cost being measured.
    algo.load_state_dict(initial)
    times = []
    for _ in range(spec["repeats"]):
        t0 = time.perf_counter()
        algo.step(sampler)
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
        algo.load_state_dict(initial)
    out["times_s"] = times
    out["median_s"] = statistics.median(times) if times else out["first_s"]
    out["params_per_task"] = sum(p.numel() for p in policy.parameters())
    sampler.close()
    return out


def _child(spec, conn):
    try:
        conn.send(measure(spec))
    except BaseException as e:  # report, so the parent can record the failure and go on
        conn.send({**spec, "error": f"{type(e).__name__}: {e}"})
    finally:
        conn.close()


def run_one(ctx, spec: dict, timeout: float) -> dict:
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(spec, send))
    proc.start()
    send.close()
    result = recv.recv() if recv.poll(timeout) else {**spec, "error": f"timed out after {timeout:.0f}s"}
    proc.join(5)
    if proc.is_alive():
        proc.kill()
        proc.join()
    if proc.exitcode not in (0, None) and "error" not in result:
        result["error"] = f"exit code {proc.exitcode}"
    return result


def _pool(rounds: list[dict]) -> dict:
    """One result from several rounds of the same measurement: median peak, median over all timed iterations."""
    ok = [r for r in rounds if "error" not in r]
    if not ok:
        return rounds[0]
    out = dict(ok[0])
    out["peak_mb"] = statistics.median(r["peak_mb"] for r in ok)
    out["times_s"] = [t for r in ok for t in r["times_s"]] or [r["first_s"] for r in ok]
    out["median_s"] = statistics.median(out["times_s"])
    if len(rounds) > 1:
        out["rounds"] = [{k: r.get(k) for k in ("peak_mb", "median_s", "first_s", "error")} for r in rounds]
    return out


def _machine(device: str, threads: int) -> dict:
    import torch

    info = {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(), "threads": threads,
            "device": device}
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            info["cpu"] = names[0]
        with open("/proc/meminfo") as f:
            info["mem_total_gb"] = round(int(f.readline().split()[1]) / 2**20, 1)
    except OSError:
        pass
    if device.startswith("cuda"):
        info["gpu"] = torch.cuda.get_device_name(0)
    try:
        import subprocess

        root = Path(__file__).resolve().parents[1]
        info["git"] = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=root, capture_output=True,
                                     text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def table(results: list[dict]) -> str:
    """Markdown table: one row per (width, K), peak MB and median ms per algorithm."""
    algos = [a for a in ALGOS if any(r["algo"] == a for r in results)]
    by = {(r["algo"], r["width"], r["K"]): r for r in results}
    widths = sorted({r["width"] for r in results})
    steps = sorted({r["K"] for r in results})
    head = "| width | K | " + " | ".join(f"{a} MB" for a in algos) + " | " + " | ".join(f"{a} ms" for a in algos) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(algos))]
    for w in widths:
        for k in steps:
            cells_m, cells_t = [], []
            for a in algos:
                r = by.get((a, w, k))
                if r is None:
                    cells_m.append("")
                    cells_t.append("")
                elif "error" in r:
                    cells_m.append("err")
                    cells_t.append("err")
                else:
                    cells_m.append(f"{r['peak_mb']:.1f}")
                    cells_t.append(f"{1000 * r['median_s']:.0f}")
            lines.append(f"| {w} | {k} | " + " | ".join(cells_m) + " | " + " | ".join(cells_t) + " |")
    return "\n".join(lines)


def check_targets(results: list[dict], width: int = 1024) -> dict:
    """The issue's targets at ``width``: MEMRL flat in K, MAML growing, ratios at K=8."""
    by = {(r["algo"], r["K"]): r for r in results if r["width"] == width and "error" not in r}
    out: dict = {"width": width}

    def get(a, k, key):
        r = by.get((a, k))
        return None if r is None else r[key]

    m1, m16 = get("memrl", 1, "peak_mb"), get("memrl", 16, "peak_mb")
    if m1 and m16:
        out["memrl_peak_K16_over_K1"] = m16 / m1
        out["memrl_flat_in_K (<= 1.2)"] = m16 / m1 <= 1.2
    maml = [(k, get("maml", k, "peak_mb")) for k in sorted({k for _, k in by})]
    maml = [(k, v) for k, v in maml if v is not None]
    if len(maml) >= 2:
        out["maml_peak_by_K"] = dict(maml)
        out["maml_grows_with_K"] = all(b > a for (_, a), (_, b) in zip(maml[:-1], maml[1:]))
    a8, m8 = get("maml", 8, "peak_mb"), get("memrl", 8, "peak_mb")
    if a8 and m8:
        out["maml_over_memrl_peak_K8"] = a8 / m8
        out["maml_over_memrl_peak_K8 (>= 4)"] = a8 / m8 >= 4
    tm, ta, tf = get("memrl", 8, "median_s"), get("maml", 8, "median_s"), get("fomaml", 8, "median_s")
    if tm and ta:
        out["memrl_over_maml_time_K8"] = tm / ta
        out["memrl_over_maml_time_K8 (<= 0.5)"] = tm / ta <= 0.5
    if tm and tf:
        out["memrl_over_fomaml_time_K8"] = tm / tf
        out["memrl_over_fomaml_time_K8 (<= 1.1)"] = tm / tf <= 1.1
    return out


def markdown(report: dict) -> str:
    """The report as markdown: command, machine, method, the table and the targets."""
    m, st = report["machine"], report["setting"]
    targets = "\n".join(f"- `{k}`: {v:.3g}" if isinstance(v, float) else f"- `{k}`: {v}"
                         for k, v in report["targets"].items() if k != "width")
    gpu = ", " + m["gpu"] if "gpu" in m else ""
    return f"""# Memory and time of one meta-iteration

Command: `python benchmarks/{report["command"]}` ({report["total_s"] / 60:.1f} min in all).

Machine: {m.get("cpu")}, {m.get("cpu_count")} cores, {m.get("mem_total_gb", "?")} GB RAM, {m["platform"]},
torch {m["torch"]}, `torch.set_num_threads({m["threads"]})`, device `{m["device"]}`{gpu};
code at `{m.get("git", "?")}`.

Setting: the paper's grid task, B={st["num_tasks"]} tasks, D={st["trajectories"]} trajectories,
H={st["horizon"]}, policy with {st["depth"]} hidden layers of the given width, β={st["beta"]}, each algorithm
with its conf/algo defaults. Peak memory: one meta-iteration in a fresh process, peak RSS (VmHWM, reset just
before the iteration) above the RSS of the same process idle just before it, with
`MALLOC_MMAP_THRESHOLD_={st["malloc_mmap_threshold"]}`. Time: median of {st["repeats"]} further
meta-iterations ({st["large_repeats"]} at width >= {st["large_width"]}), each from the same initial w,
pooled over {st.get("rounds", 1)} interleaved round(s) of the whole grid (median peak over rounds).

{table(report["results"])}

Targets at width {report["targets"].get("width")}:

{targets}
"""


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    widths = sorted({r["width"] for r in results})
    fig, axes = plt.subplots(2, len(widths), figsize=(4 * len(widths), 7), squeeze=False)
    for j, w in enumerate(widths):
        for a in ALGOS:
            rs = sorted((r for r in results if r["algo"] == a and r["width"] == w and "error" not in r),
                        key=lambda r: r["K"])
            if not rs:
                continue
            ks = [r["K"] for r in rs]
            axes[0, j].plot(ks, [r["peak_mb"] for r in rs], "-o", label=a, ms=4)
            axes[1, j].plot(ks, [1000 * r["median_s"] for r in rs], "-o", label=a, ms=4)
        axes[0, j].set_title(f"hidden width {w}")
        axes[1, j].set_xlabel("inner steps K")
        for ax in axes[:, j]:
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.grid(True, which="both", lw=0.3)
    axes[0, 0].set_ylabel("peak memory of one meta-iteration (MB)")
    axes[1, 0].set_ylabel("median time per meta-iteration (ms)")
    axes[0, -1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny grid (widths 16, 64; K 1, 4; 1 repeat)")
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--widths", nargs="+", type=int, default=None)
    parser.add_argument("--steps", nargs="+", type=int, default=None, help="the values of K")
    parser.add_argument("--repeats", type=int, default=5, help="timed meta-iterations per measurement")
    parser.add_argument("--large-width", type=int, default=4096,
                        help="widths >= this get --large-repeats timed iterations instead")
    parser.add_argument("--large-repeats", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=1,
                        help="run the whole grid this many times, interleaved, and pool the rounds (medians): on a "
                             "shared machine, load changes over minutes, and interleaving spreads it over algorithms")
    parser.add_argument("--trajectories", type=int, default=10, help="D, trajectories per task (paper: 10)")
    parser.add_argument("--horizon", type=int, default=20, help="H (conf/env default: 20)")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads in each measurement")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per measurement")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--name", default="memory_time", help="file stem of the JSON and PNG")
    args = parser.parse_args(argv)
    widths = args.widths or ([16, 64] if args.quick else list(WIDTHS))
    steps = args.steps or ([1, 4] if args.quick else list(STEPS))
    repeats = 1 if args.quick else args.repeats

    os.environ.setdefault("MALLOC_MMAP_THRESHOLD_", str(MMAP_THRESHOLD))   # inherited by the fork server
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["torch", "torchrl", "tensordict", "memrl_trl.meta", "memrl_trl.adaptation",
                                "memrl_trl.envs", "memrl_trl.modules"])
    specs = [dict(algo=a, width=w, K=k, device=args.device, threads=args.threads, trajectories=args.trajectories,
                  horizon=args.horizon, repeats=args.large_repeats if w >= args.large_width else repeats)
             for w in widths for k in steps for a in args.algos]
    machine = _machine(args.device, args.threads)   # before the runs: the code they import is the code described
    rounds: list[list[dict]] = [[] for _ in specs]
    start = time.perf_counter()
    n = len(specs) * args.rounds
    for rnd in range(args.rounds):
        for i, spec in enumerate(specs):
            r = run_one(ctx, spec, args.timeout)
            rounds[i].append(r)
            msg = r.get("error") or f"peak {r['peak_mb']:8.1f} MB  median {1000 * r['median_s']:9.1f} ms"
            print(f"[{rnd * len(specs) + i + 1:3d}/{n}] {spec['algo']:9s} width {spec['width']:5d} "
                  f"K {spec['K']:2d}: {msg}", flush=True)
    results = [_pool(rs) for rs in rounds]
    total = time.perf_counter() - start
    report = {
        "machine": machine,
        "setting": {"num_tasks": 2, "trajectories": args.trajectories, "horizon": args.horizon, "depth": 2,
                    "beta": 0.02, "repeats": repeats, "rounds": args.rounds, "large_width": args.large_width,
                    "large_repeats": args.large_repeats, "malloc_mmap_threshold": os.environ["MALLOC_MMAP_THRESHOLD_"],
                    "quick": args.quick},
        "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
        "total_s": total,
        "results": results,
        "targets": check_targets(results),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    from memrl_trl.rundir import compact_json

    (args.out / f"{args.name}.json").write_text(compact_json(report) + "\n")
    plot(results, args.out / f"{args.name}.png")
    (args.out / f"{args.name}.md").write_text(markdown(report))
    print()
    print(table(results))
    print()
    print(json.dumps(report["targets"], indent=2))
    print(f"total {total:.0f}s; wrote {args.out / (args.name + '.json')} and .png")
    return report


if __name__ == "__main__":
    main()
