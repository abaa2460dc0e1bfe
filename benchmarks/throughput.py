"""Time per MEMRL meta-iteration and transitions per second: the project's pipeline against two references.

One meta-iteration is K = 8 inner steps for B tasks at once, each one batch of B×D trajectories of H = 20 steps
plus one policy-gradient update (Algorithm 1, steps 6 and 8); it samples B·D·H·K transitions. Measured, in
one run and interleaved (so that the load of a shared machine hits every implementation alike):

* ``torchrl/collector`` — the project's default: ``MEMRL.step`` with a ``TrajectorySampler`` over a TorchRL
  ``Collector`` (``GridNavigationEnv`` [B, D], task-stacked ``ProbabilisticActor``, TensorDict batches);
* ``torchrl/direct`` — the same objects with ``TrajectorySampler(..., backend="direct")`` (identical batches
  from the same seeds, without the per-step TensorDict machinery);
* ``torchrl/collector+torch-categorical`` (sizes a and b only) — the default with torch's own Categorical,
  to show what inverse-CDF sampling buys;
* ``pure-torch`` — the same algorithm as a minimal loop on plain tensors, all tasks at once
  (``benchmarks/loops.py``); the floor the pipeline is held to;
* ``gym-per-task`` — the same algorithm as a per-task loop over gymnasium vector envs with a torch policy,
  the way learn2learn- or pytorch-maml-rl-style code runs it (``benchmarks/loops.py``).

Sizes: (a) the paper's, B=2, D=10; (b) B=64, D=100; and the curve over B ∈ {1, 4, 16, 64, 256} at D=10.
Width 64, two hidden layers, K=8, H=20. For (b) it also measures the matrix-multiply floor: the batched GEMMs
one meta-iteration cannot avoid (the policy's forward pass at every sampling step, and the forward and
backward passes of the loss), timed alone on preallocated tensors.

Usage::

    python benchmarks/throughput.py            # everything, a few minutes on 2 cores
    python benchmarks/throughput.py --quick    # small sizes and few repeats, about a minute (the test runs it)

It prints a table and writes ``throughput.json``, ``throughput.png`` and ``throughput.md`` under ``--out``
(default ``benchmarks/results``). Wall-clock medians are the headline numbers; CPU-time medians are recorded
too, since on a shared machine they are less disturbed by other processes.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from benchmarks.loops import PerTaskGymLoop, PureTorchMEMRL, policy_params  # noqa: E402
from memrl_trl.adaptation import ProximalAscent, TrajectorySampler  # noqa: E402
from memrl_trl.envs import GridNavigationEnv  # noqa: E402
from memrl_trl.meta import MEMRL  # noqa: E402
from memrl_trl.modules import make_policy  # noqa: E402
from memrl_trl.objectives import Estimator  # noqa: E402
from memrl_trl.rundir import compact_json  # noqa: E402

H, K, WIDTH, DEPTH, SIZE = 20, 8, 64, 2, 5
HYPER = dict(beta=0.02, lam=2.0, alpha=0.1, gamma=0.99)
IMPLS = ("torchrl/collector", "torchrl/direct", "torchrl/collector+torch-categorical", "pure-torch", "gym-per-task")
COLORS = dict(zip(IMPLS, ("tab:blue", "tab:orange", "tab:purple", "tab:green", "tab:red")))
TARGETS = {"a_ms": 40.0, "a_vs_pure": 1.5, "b_transitions_per_s": 2.0e6, "b_vs_pure": 1.1, "b_vs_gym": 10.0}


def _goals(B: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(-SIZE, SIZE + 1, (B, 2), generator=g).float()


def build(impl: str, B: int, D: int):
    """A ``(step, close)`` pair: ``step()`` runs one meta-iteration of ``impl`` at batch [B, D]."""
    goals = _goals(B)
    torch.manual_seed(0)
    dist = "torch" if impl.endswith("torch-categorical") else "inverse_cdf"
    actor = make_policy(hidden=WIDTH, depth=DEPTH, obs_scale=float(SIZE), seed=0, distribution=dist)
    if impl.startswith("torchrl"):
        env = GridNavigationEnv(num_tasks=B, num_trajectories=D, size=SIZE, horizon=H, goals=goals, seed=0)
        algo = MEMRL(actor, ProximalAscent(steps=K, beta=HYPER["beta"]), lam=HYPER["lam"], alpha=HYPER["alpha"],
                     meta_batch_size=B, estimator=Estimator(gamma=HYPER["gamma"]))
        sampler = TrajectorySampler(env, actor, backend="direct" if impl == "torchrl/direct" else "collector")
        return (lambda: algo.step(sampler)), sampler.close
    if impl == "pure-torch":
        loop = PureTorchMEMRL(policy_params(actor), goals, D=D, H=H, K=K, size=SIZE, **HYPER)
        return loop.step, (lambda: None)
    if impl == "gym-per-task":
        loop = PerTaskGymLoop(actor, goals, D=D, H=H, K=K, size=SIZE, **HYPER)
        return loop.step, loop.close
    raise ValueError(f"unknown implementation {impl!r}; choose from {IMPLS}")


def time_impls(impls: list[str], B: int, D: int, repeats: dict[str, int]) -> dict[str, dict]:
    """Median wall and CPU time per meta-iteration of each impl, measured round-robin after one warm-up."""
    built = {impl: build(impl, B, D) for impl in impls}
    for impl in impls:
        built[impl][0]()                                     # warm-up: first-call allocations, lazy inits
    wall = {impl: [] for impl in impls}
    cpu = {impl: [] for impl in impls}
    for r in range(max(repeats.values())):
        order = impls[r % len(impls):] + impls[:r % len(impls)]
        for impl in order:
            if len(wall[impl]) >= repeats[impl]:
                continue
            c0, t0 = time.process_time(), time.perf_counter()
            built[impl][0]()
            wall[impl].append(time.perf_counter() - t0)
            cpu[impl].append(time.process_time() - c0)
    for impl in impls:
        built[impl][1]()
    n = B * D * H * K
    out = {}
    for impl in impls:
        med = statistics.median(wall[impl])
        out[impl] = {"B": B, "D": D, "ms": 1e3 * med, "cpu_ms": 1e3 * statistics.median(cpu[impl]),
                     "transitions_per_s": n / med, "repeats": len(wall[impl]),
                     "ms_all": [round(1e3 * t, 3) for t in wall[impl]]}
    return out


def matmul_floor(B: int, D: int, repeats: int = 5, H: int = H, K: int = K,
                 sizes: tuple[int, ...] = (2, *[WIDTH] * DEPTH, 5)) -> dict:
    """The GEMMs of one meta-iteration alone, on preallocated tensors: K × (H sampling forwards of the MLP of layer
    ``sizes`` on [B, D] states + the loss's forward on all [B, D·H] states + its backward: weight gradients, and
    input gradients past the first layer). The defaults are the grid's; ``benchmarks/point_nav.py`` passes its own."""
    sizes = list(sizes)
    g = torch.Generator().manual_seed(0)
    W = [torch.randn(B, o, i, generator=g) for i, o in zip(sizes[:-1], sizes[1:])]
    small = [torch.randn(B, D, i, generator=g) for i in sizes[:-1]]
    big = [torch.randn(B, D * H, i, generator=g) for i in sizes[:-1]]
    grads = [torch.randn(B, D * H, o, generator=g) for o in sizes[1:]]
    Wt = [w.transpose(1, 2) for w in W]

    def inner_step():
        for _ in range(H):                                    # sampling: one policy forward per step
            for x, wt in zip(small, Wt):
                torch.bmm(x, wt)
        for x, wt in zip(big, Wt):                            # loss forward over the whole batch
            torch.bmm(x, wt)
        for j, (x, gy) in enumerate(zip(big, grads)):         # backward: weight grads, input grads past layer 1
            torch.bmm(gy.transpose(1, 2), x)
            if j > 0:
                torch.bmm(gy, W[j])

    inner_step()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        inner_step()
        ts.append(time.perf_counter() - t0)
    ms = 1e3 * K * statistics.median(ts)
    macs = [i * o for i, o in zip(sizes[:-1], sizes[1:])]
    flops = 2 * B * D * H * K * (3 * sum(macs) + sum(macs[1:]))
    return {"B": B, "D": D, "ms": ms, "transitions_per_s": B * D * H * K / (ms / 1e3), "gflops": flops / ms / 1e6}


def _machine() -> dict:
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import gymnasium
    import tensordict
    import torchrl
    return {"cpu": model, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "torch": torch.__version__, "torchrl": torchrl.__version__,
            "tensordict": tensordict.__version__, "gymnasium": gymnasium.__version__,
            "loadavg_start": list(os.getloadavg())}


def _fmt_rate(x: float) -> str:
    return f"{x / 1e6:.3f}M" if x >= 1e5 else f"{x / 1e3:.1f}k"


def _targets(a: dict, b: dict) -> list[dict]:
    """Each target of the issue, for both project backends, with the measured value and whether it is met."""
    rows = []
    for impl in ("torchrl/collector", "torchrl/direct"):
        pa, pb = a[impl], b[impl]
        checks = [
            ("(a) ms per meta-iteration", pa["ms"], f"<= {TARGETS['a_ms']:g}", pa["ms"] <= TARGETS["a_ms"]),
            ("(a) time / pure-torch", pa["ms"] / a["pure-torch"]["ms"], f"<= {TARGETS['a_vs_pure']:g}",
             pa["ms"] / a["pure-torch"]["ms"] <= TARGETS["a_vs_pure"]),
            ("(b) transitions/s", pb["transitions_per_s"], f">= {TARGETS['b_transitions_per_s']:.0e}",
             pb["transitions_per_s"] >= TARGETS["b_transitions_per_s"]),
            ("(b) time / pure-torch", pb["ms"] / b["pure-torch"]["ms"], f"<= {TARGETS['b_vs_pure']:g}",
             pb["ms"] / b["pure-torch"]["ms"] <= TARGETS["b_vs_pure"]),
        ]
        if "gym-per-task" in b:
            speedup = b["gym-per-task"]["ms"] / pb["ms"]
            checks.append(("(b) speed-up over gym-per-task", speedup, f">= {TARGETS['b_vs_gym']:g}",
                           speedup >= TARGETS["b_vs_gym"]))
        rows += [{"impl": impl, "target": t, "value": v, "goal": goal, "met": bool(ok)} for t, v, goal, ok in checks]
    return rows


def table(report: dict) -> str:
    lines = ["| size | B | D | implementation | ms / meta-iteration | CPU ms | transitions/s | vs pure-torch |",
             "|---|---|---|---|---|---|---|---|"]
    for label, block in report["sizes"].items():
        pure = block["results"].get("pure-torch")
        for impl, r in block["results"].items():
            ratio = f"{r['ms'] / pure['ms']:.2f}×" if pure else ""
            lines.append(f"| {label} | {r['B']} | {r['D']} | {impl} | {r['ms']:.1f} | {r['cpu_ms']:.1f} | "
                         f"{_fmt_rate(r['transitions_per_s'])} | {ratio} |")
        if "floor" in block:
            f = block["floor"]
            lines.append(f"| {label} | {f['B']} | {f['D']} | matmul floor ({f['gflops']:.0f} GFLOP/s) | "
                         f"{f['ms']:.1f} | | {_fmt_rate(f['transitions_per_s'])} | |")
    return "\n".join(lines)


def curve_table(report: dict) -> str:
    impls = list(next(iter(report["curve"].values())).keys())
    lines = ["| B | " + " | ".join(impls) + " |", "|---|" + "---|" * len(impls)]
    for B, res in report["curve"].items():
        lines.append(f"| {B} | " + " | ".join(f"{res[i]['ms']:.1f}" for i in impls) + " |")
    return "\n".join(lines)


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    Bs = [int(b) for b in report["curve"]]
    impls = list(next(iter(report["curve"].values())).keys())
    for impl in impls:
        ax1.plot(Bs, [report["curve"][str(b)][impl]["ms"] for b in Bs], "o-", label=impl, color=COLORS[impl])
    ax1.set(xscale="log", yscale="log", xlabel=f"tasks B (D = {report['curve_D']})",
            ylabel="ms per meta-iteration", title="time per meta-iteration vs B")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=8)
    labels = list(report["sizes"])
    impls2 = [i for i in IMPLS if all(i in report["sizes"][s]["results"] for s in labels)]
    width = 0.8 / max(1, len(impls2))
    for j, impl in enumerate(impls2):
        ax2.bar([x + j * width for x in range(len(labels))],
                [report["sizes"][s]["results"][impl]["transitions_per_s"] for s in labels], width, label=impl,
                color=COLORS[impl])
    for x, s in enumerate(labels):
        if "floor" in report["sizes"][s]:
            ax2.hlines(report["sizes"][s]["floor"]["transitions_per_s"], x - width / 2, x + 0.8 - width / 2, colors="k",
                       linestyles="--", label="matmul floor")
    ax2.set_xticks([x + 0.4 - width / 2 for x in range(len(labels))], labels)
    ax2.set(yscale="log", ylabel="transitions / s", title="throughput (median)")
    ax2.legend(fontsize=8)
    fig.suptitle(f"MEMRL meta-iteration, K={K}, H={H}, width {WIDTH}; {report['machine']['cpu']}, "
                 f"{report['threads']} thread(s)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def markdown(report: dict) -> str:
    m = report["machine"]
    t = ["| backend | target | measured | goal | met |", "|---|---|---|---|---|"]
    for r in report["targets"]:
        v = _fmt_rate(r["value"]) if "transitions" in r["target"] else f"{r['value']:.2f}"
        t.append(f"| {r['impl']} | {r['target']} | {v} | {r['goal']} | {'yes' if r['met'] else 'no'} |")
    notes = []
    floor = report["sizes"]["(b)"].get("floor")
    if floor and floor["transitions_per_s"] < TARGETS["b_transitions_per_s"]:
        rate, goal = _fmt_rate(floor["transitions_per_s"]), _fmt_rate(TARGETS["b_transitions_per_s"])
        notes.append(f"- In this run the matmul floor of (b) alone is {rate} transitions/s ({floor['gflops']:.0f} "
                     f"GFLOP/s), below the {goal}/s target: no implementation of this algorithm meets it on this "
                     "machine at this load and thread count.")
    pure = report["sizes"]["(b)"]["results"].get("pure-torch")
    if floor and pure and not report["quick"]:
        notes.append(f"- (b): pure-torch spends {pure['ms'] / floor['ms']:.1f}× the matmul floor; the rest is "
                     "elementwise work on the [B, D·H, width] activations (tanh and its backward, bias add and its "
                     "gradient, log-softmax), memory-bound at this size.")
    for label, threads in report.get("b_threads", {}).items():
        runs = ", ".join(f"{impl} {r['ms']:.0f} ms ({_fmt_rate(r['transitions_per_s'])}/s)"
                         for impl, r in threads["results"].items())
        floor_n = threads["floor"]
        notes.append(f"- (b) with {label} threads: {runs}; matmul floor {floor_n['ms']:.0f} ms "
                     f"({_fmt_rate(floor_n['transitions_per_s'])}/s). On a machine whose other core is busy, a "
                     "second thread waits for it; compare with the 1-thread rows only when the machine is idle.")
    extra = "\n".join(notes) + "\n" if notes else ""
    return f"""# Throughput of one MEMRL meta-iteration

Command: `{report['command']}`{' (quick mode: small sizes, few repeats)' if report['quick'] else ''}; commit
{report.get('commit', 'not recorded')}.

Machine: {m['cpu']}, {m['cpu_count']} cores, {m['platform']}; torch {m['torch']}, torchrl {m['torchrl']},
tensordict {m['tensordict']}, gymnasium {m['gymnasium']}; `torch.set_num_threads({report['threads']})`.
The machine was shared with other jobs while this ran (load average {m['loadavg_start'][0]:.1f} at the start,
{report['loadavg_end'][0]:.1f} at the end on {m['cpu_count']} cores): read the ratios, measured interleaved in one
run, before the absolute numbers. Medians of wall-clock time; "CPU ms" is the median process CPU time, less
disturbed by the other jobs (with one thread, it is what the wall time would be on an idle core).

K = {K} inner steps, H = {H}, width {WIDTH} × {DEPTH} hidden layers; one meta-iteration samples B·D·H·K transitions.

{table(report)}

Time per meta-iteration (ms) against B, D = {report['curve_D']}:

{curve_table(report)}

Targets of issue 4:

{chr(10).join(t)}

{extra}
![throughput](throughput.png)
"""


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small sizes and few repeats (about a minute)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads for the run (default 1)")
    p.add_argument("--b-threads", default="", help="also time (b) with these thread counts, e.g. '2'")
    p.add_argument("--repeats", type=int, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.quick:
        sizes = {"(a)": (2, 10), "(b)": (8, 20)}
        curve_B, curve_D, reps, big_reps = (1, 4), 10, args.repeats or 3, 1
    else:
        sizes = {"(a)": (2, 10), "(b)": (64, 100)}
        curve_B, curve_D, reps, big_reps = (1, 4, 16, 64, 256), 10, args.repeats or 7, 2
    from experiments._common import git_commit

    cli = argv if argv is not None else sys.argv[1:]
    report = {"command": " ".join(["python", "benchmarks/throughput.py", *cli]), "commit": git_commit(),
              "quick": args.quick, "threads": args.threads, "machine": _machine(),
              "setting": {"H": H, "K": K, "width": WIDTH, "depth": DEPTH, "size": SIZE, **HYPER},
              "sizes": {}, "curve": {}, "curve_D": curve_D}
    for label, (B, D) in sizes.items():
        heavy = B * D >= 2000
        rep = {i: (big_reps if heavy and i == "gym-per-task" else reps) for i in IMPLS}
        print(f"{label}: B={B}, D={D} ...", flush=True)
        block = {"results": time_impls(list(IMPLS), B, D, rep)}
        if label == "(b)":
            block["floor"] = matmul_floor(B, D)
        report["sizes"][label] = block
    for B in curve_B:
        print(f"curve: B={B}, D={curve_D} ...", flush=True)
        impls = [i for i in IMPLS if i != "torchrl/collector+torch-categorical"]
        rep = {i: (big_reps if B >= 64 and i == "gym-per-task" else reps) for i in impls}
        report["curve"][str(B)] = time_impls(impls, B, curve_D, rep)
    if args.b_threads:
        report["b_threads"] = {}
        B, D = sizes["(b)"]
        for n in (int(x) for x in args.b_threads.split(",")):
            torch.set_num_threads(n)
            impls = ["torchrl/collector", "torchrl/direct", "pure-torch"]
            print(f"(b) with {n} thread(s) ...", flush=True)
            report["b_threads"][str(n)] = {"results": time_impls(impls, B, D, {i: reps for i in impls}),
                                           "floor": matmul_floor(B, D)}
        torch.set_num_threads(args.threads)
    report["targets"] = _targets(report["sizes"]["(a)"]["results"], report["sizes"]["(b)"]["results"])
    report["loadavg_end"] = list(os.getloadavg())
    print(table(report))
    print()
    print(curve_table(report))
    print()
    for r in report["targets"]:
        print(f"{r['impl']:>18s}  {r['target']:<32s} {r['value']:>12.4g}  goal {r['goal']:<10s} "
              f"{'met' if r['met'] else 'MISSED'}")
    (out / "throughput.json").write_text(compact_json(report) + "\n")
    plot(report, out / "throughput.png")
    (out / "throughput.md").write_text(markdown(report))
    print(f"wrote {out / 'throughput.json'}, throughput.png and throughput.md", flush=True)
    return report


if __name__ == "__main__":
    main()
