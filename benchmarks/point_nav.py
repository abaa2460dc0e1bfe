"""MEMRL meta-iterations per second on MAML's 2-D point navigation: the project's pipeline against a pure-torch loop.

One meta-iteration is K inner steps for B tasks at once, each one fresh batch of B×D trajectories of H = 100 steps
from the Gaussian MLP policy (64×64 tanh, learned state-independent σ) plus one policy-gradient update, then the
meta step (Algorithm 1, steps 6 and 8); it samples K·B·D·H transitions. At the issue's size, B = 20 tasks ×
D = 20 trajectories × H = 100 with K = 2, that is 80,000 transitions. Measured in one run, interleaved (so that the
load of a shared machine hits every implementation alike):

* ``torchrl/direct`` — ``MEMRL.step`` with ``TrajectorySampler(..., backend="direct")`` on ``PointNavigationEnv``
  [B, D] and the task-stacked ``make_gaussian_policy`` actor (the point_nav preset's sampler);
* ``torchrl/collector`` — the same with TorchRL's ``Collector`` (identical batches from the same seeds);
* ``pure-torch`` — the same algorithm as a minimal loop on plain tensors (``benchmarks/loops_point.py``), which
  draws the same random numbers and reaches the same w; the floor the pipeline is held to;
* ``torchrl/direct+linear-baseline+normalized`` — the project with ``baseline="linear"`` and
  ``normalize_advantages=True`` (the point_nav experiment preset's estimator), to show what the baseline fit
  costs; it has no pure-torch counterpart;
* ``torchrl/direct+fast-tanh`` — ``torchrl/direct`` with the policy's ``activation="fast_tanh"``
  (:mod:`memrl_trl.modules.fast_tanh`: 2σ(2x) - 1 with tanh's backward; other floats);
* ``pure-torch/reuse-rollout-mean`` and ``pure-torch/tanh-as-sigmoid`` — what two changes would buy, measured on the
  pure-torch loop: the estimator reusing the rollout's means (their graph kept) instead of a second forward pass
  over all states (the pipeline does not make it), and tanh computed as 2σ(2x) - 1 by plain autograd.

A ``sampling only`` block times one batch of the direct sampler against the pure-torch rollout, which separates
the sampling from the gradient work. A ``whole train() loop`` row runs ``trainer.train`` on ``experiment=point_nav``
(the peers' estimator and init) at the same [B, D] and K for ``--loop-iterations`` iterations, and a second one with
``policy.activation=fast_tanh``, alternating, 3 runs each: their transitions/s are over the loop, with the
evaluations and the final figures and summary timed apart. β = 1e-4, λ = 1, α = 0.1, baseline ``"none"``
elsewhere: the values set the arithmetic, not the speed (every implementation does the same operations whatever
they are). Every row runs with glibc keeping freed memory for reuse
(``memrl_trl.allocator.keep_freed_memory``, which ``train()`` applies by default), set once at the start; ``--malloc
system`` runs every row with glibc's own malloc instead.

The throughput of pytorch-maml-rl's whole pipeline on this task, about 13k transitions/s, is quoted as a
constant: it was measured earlier by the team on this machine, not by this script.

Usage::

    python benchmarks/point_nav.py            # the issue's size, about a minute on 2 cores
    python benchmarks/point_nav.py --quick    # small B and D, few repeats, seconds (the test runs it)
    python benchmarks/point_nav.py --K 8      # more inner steps
    python benchmarks/point_nav.py --malloc system   # glibc's own malloc in every row

It prints a table and writes ``point_nav.json``, ``point_nav.png`` and ``point_nav.md`` under ``--out`` (default
``benchmarks/results``). Wall-clock medians are the headline numbers; CPU-time medians are recorded too, since on
a shared machine they are less disturbed by other processes.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from benchmarks import scaling, throughput  # noqa: E402
from benchmarks.loops_point import PureTorchPointMEMRL, point_policy_params  # noqa: E402
from memrl_trl.adaptation import ProximalAscent, TrajectorySampler  # noqa: E402
from memrl_trl.allocator import keep_freed_memory  # noqa: E402
from memrl_trl.envs import PointNavigationEnv  # noqa: E402
from memrl_trl.meta import MEMRL  # noqa: E402
from memrl_trl.modules.gaussian import make_gaussian_policy  # noqa: E402
from memrl_trl.objectives import Estimator  # noqa: E402
from memrl_trl.rundir import compact_json  # noqa: E402

H, WIDTH, DEPTH = 100, 64, 2
HYPER = dict(beta=1e-4, lam=1.0, alpha=0.1, gamma=0.99)   # small enough that w stays finite: no baseline
#: the pure-torch loop's variants (``benchmarks/loops_point.py``): what each change would buy
VARIANTS = {"pure-torch/reuse-rollout-mean": {"reuse_rollout_mean": True},
            "pure-torch/tanh-as-sigmoid": {"activation": "sigmoid"}}
IMPLS = ("torchrl/direct", "torchrl/collector", "pure-torch", "torchrl/direct+linear-baseline+normalized",
         "torchrl/direct+fast-tanh", *VARIANTS)
SAMPLING = ("torchrl/direct", "pure-torch")
COLORS = dict(zip(IMPLS, ("tab:orange", "tab:blue", "tab:green", "tab:purple", "tab:red", "tab:olive", "tab:cyan")))
TARGETS = {"transitions_per_s": 1.0e6, "vs_pure": 1.3}
#: quoted, not measured by this script
PYTORCH_MAML_RL = {"name": "pytorch-maml-rl (whole pipeline)", "transitions_per_s": 13_000,
                   "source": "measured earlier by the team on this machine, not by this script"}


def _tasks(B: int, seed: int = 0):
    """B goals from the benchmark's distribution U[-0.5, 0.5]², the same for every implementation."""
    return PointNavigationEnv(num_tasks=B, num_trajectories=1, horizon=H).sample_tasks(
        B, torch.Generator().manual_seed(seed))


def _actor(activation: str = "tanh"):
    return make_gaussian_policy(obs_dim=2, action_dim=2, hidden=WIDTH, depth=DEPTH, activation=activation,
                                init_std=1.0, distribution="normal", seed=0)


@dataclass
class Bench:
    """One implementation under test: ``run()`` is timed; ``reset()`` and ``finite()`` run outside the timing."""

    run: Callable[[], object]
    close: Callable[[], None] = lambda: None
    reset: Callable[[], None] = lambda: None
    finite: Callable[[], bool] = lambda: True


def _all_finite(tensors) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


def build(impl: str, B: int, D: int, K: int) -> Bench:
    """``impl``'s meta-iteration at batch [B, D]: ``run()`` is one ``step``, ``reset()`` restores the initial w."""
    tasks, actor = _tasks(B), _actor("fast_tanh" if impl.endswith("fast-tanh") else "tanh")
    if impl.startswith("torchrl"):
        linear = impl.endswith("linear-baseline+normalized")
        env = PointNavigationEnv(num_tasks=B, num_trajectories=D, horizon=H, seed=0)
        algo = MEMRL(actor, ProximalAscent(steps=K, beta=HYPER["beta"]), lam=HYPER["lam"], alpha=HYPER["alpha"],
                     meta_batch_size=B, estimator=Estimator(gamma=HYPER["gamma"], normalize_advantages=linear,
                                                             baseline="linear" if linear else "none"))
        sampler = TrajectorySampler(env, actor, backend="collector" if impl == "torchrl/collector" else "direct")
        sampler.set_tasks(tasks)
        w0 = algo.state_dict()
        return Bench(run=lambda: algo.step(sampler), close=sampler.close, reset=lambda: algo.load_state_dict(w0),
                     finite=lambda: _all_finite(algo.w.values(True, True)))
    if impl == "pure-torch" or impl in VARIANTS:
        w0 = point_policy_params(actor)
        loop = PureTorchPointMEMRL(w0, tasks["goal"], D=D, H=H, K=K, **HYPER, **VARIANTS.get(impl, {}))

        def reset():
            loop.w = [p.clone() for p in w0]

        return Bench(run=loop.step, reset=reset, finite=lambda: _all_finite(loop.w))
    raise ValueError(f"unknown implementation {impl!r}; choose from {IMPLS}")


def build_sampling(impl: str, B: int, D: int) -> Bench:
    """``run()`` draws one [B, D, H] batch at θ = w stacked for every task (θ does not change between calls)."""
    tasks, actor = _tasks(B), _actor()
    if impl == "torchrl/direct":
        from tensordict import TensorDict

        env = PointNavigationEnv(num_tasks=B, num_trajectories=D, horizon=H, seed=0)
        sampler = TrajectorySampler(env, actor, backend="direct")
        sampler.set_tasks(tasks)
        theta = TensorDict.from_module(actor).data.expand(B).clone()
        return Bench(run=lambda: sampler.sample(theta), close=sampler.close)
    if impl == "pure-torch":
        loop = PureTorchPointMEMRL(point_policy_params(actor), tasks["goal"], D=D, H=H, K=1, **HYPER)
        theta = [p.expand(B, *p.shape).clone() for p in loop.w]
        return Bench(run=lambda: loop.rollout(theta))
    raise ValueError(f"unknown sampling implementation {impl!r}; choose from {SAMPLING}")


def time_calls(built: dict[str, Bench], repeats: int, transitions: int) -> dict[str, dict]:
    """Median wall and CPU time of each ``run()``, measured round-robin (rotating the order) after one warm-up each.

    Every call starts from the same state (``reset()`` before it, untimed), so all repeats do the same work.
    """
    names = list(built)
    for name in names:
        built[name].reset()
        built[name].run()                                    # warm-up: first-call allocations, lazy inits
    wall = {name: [] for name in names}
    cpu = {name: [] for name in names}
    finite = {name: True for name in names}
    for r in range(repeats):
        for name in names[r % len(names):] + names[:r % len(names)]:
            bench = built[name]
            bench.reset()
            c0, t0 = time.process_time(), time.perf_counter()
            bench.run()
            wall[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            finite[name] &= bench.finite()
    for name in names:
        built[name].close()
    out = {}
    for name in names:
        med = statistics.median(wall[name])
        out[name] = {"ms": 1e3 * med, "cpu_ms": 1e3 * statistics.median(cpu[name]),
                     "transitions_per_s": transitions / med, "repeats": len(wall[name]), "finite": finite[name],
                     "ms_all": [round(1e3 * t, 3) for t in wall[name]]}
    return out


#: the policy activations the whole-loop rows train with, alternating (report keys "whole_loop" and "whole_loop_<name>")
LOOP_ACTIVATIONS = ("tanh", "fast_tanh")


def _loop_key(activation: str) -> str:
    """The report's key of the whole-loop row that trains with ``activation``."""
    return "whole_loop" if activation == "tanh" else f"whole_loop_{activation}"


def whole_loops(B: int, D: int, K: int, iterations: int, repeats: int, keep_memory: bool = True) -> dict:
    """``trainer.train`` on ``experiment=point_nav`` (the peers' estimator, their init) at [B, D], K inner steps,
    ``iterations`` meta-iterations, once per activation of :data:`LOOP_ACTIVATIONS` per round (alternating, so that
    the load of a shared machine hits both alike), ``repeats`` rounds. For each activation: the median over its runs
    of the loop's time, which is the call's wall time less its evaluations (t = 0 and the last, on 100 held-out goals)
    and its final checkpoint, figures and summary, each reported apart. Everything else a run does is in the loop:
    sampling, the inner and meta steps, the progress and metrics bookkeeping, the checkpoints in between
    (``checkpoint_interval`` = 10)."""
    import tempfile

    from memrl_trl import run_state
    from memrl_trl.cli import compose_config
    from memrl_trl.trainer import train

    cfgs = {act: compose_config("experiment=point_nav", "transitions=null", f"iterations={iterations}",
                                f"eval_interval={iterations}", "progress=false", "logger=none", f"inner.steps={K}",
                                f"algo.meta_batch_size={B}", f"env.num_trajectories={D}",
                                f"num_threads={torch.get_num_threads()}",
                                f"keep_freed_memory={str(keep_memory).lower()}", f"policy.activation={act}")
            for act in LOOP_ACTIVATIONS}
    spent = {"evaluate": 0.0, "finish": 0.0}

    def timed(name, method):
        def call(self, *a, **k):
            t0 = time.perf_counter()
            try:
                return method(self, *a, **k)
            finally:
                spent[name] += time.perf_counter() - t0
        return call

    originals = {name: getattr(run_state.Run, name) for name in spent}
    runs: dict[str, list[dict]] = {act: [] for act in cfgs}
    try:
        for name, method in originals.items():
            setattr(run_state.Run, name, timed(name, method))
        for _ in range(repeats):
            for act, cfg in cfgs.items():
                spent.update(evaluate=0.0, finish=0.0)
                with tempfile.TemporaryDirectory() as out:
                    t0 = time.perf_counter()
                    summary = train(cfg, out)
                    wall = time.perf_counter() - t0
                runs[act].append({"wall_s": wall, "evaluation_s": spent["evaluate"], "finish_s": spent["finish"],
                                  "loop_s": wall - spent["evaluate"] - spent["finish"],
                                  "transitions": summary["train_transitions"]})
    finally:
        for name, method in originals.items():
            setattr(run_state.Run, name, method)
    report = {}
    for act, rs in runs.items():
        loop, transitions = statistics.median(r["loop_s"] for r in rs), rs[0]["transitions"]
        report[_loop_key(act)] = {
            "activation": act, "iterations": iterations, "repeats": repeats, "transitions": transitions,
            "ms": 1e3 * loop / iterations, "transitions_per_s": transitions / loop,
            "evaluation_s": statistics.median(r["evaluation_s"] for r in rs),
            "finish_s": statistics.median(r["finish_s"] for r in rs), "runs": rs}
    return report


def matmul_floor(B: int, D: int, K: int, repeats: int = 5) -> dict:
    """The batched GEMMs one meta-iteration cannot avoid, alone (the grid benchmark's measurement, with this MLP:
    2 → 64 → 64 → 2, H = 100)."""
    return throughput.matmul_floor(B, D, repeats=repeats, H=H, K=K, sizes=(2, *[WIDTH] * DEPTH, 2))


def parameter_drift(B: int, D: int, K: int, iterations: int = 3) -> list[dict]:
    """max |w| after each of a few successive meta-iterations without the reset (pure-torch; same w as the project)."""
    loop = PureTorchPointMEMRL(point_policy_params(_actor()), _tasks(B)["goal"], D=D, H=H, K=K, **HYPER)
    out = []
    for t in range(iterations):
        loop.step()
        finite = _all_finite(loop.w)
        out.append({"iteration": t + 1, "finite": finite,
                    "max_abs_w": max(float(p.abs().max()) for p in loop.w) if finite else None})
        if not finite:
            break
    return out


def _machine() -> dict:
    return throughput._machine()


def _fmt_rate(x: float) -> str:
    return f"{x / 1e6:.3f}M" if x >= 1e5 else f"{x / 1e3:.1f}k"


def _targets(results: dict, threads: int) -> list[dict]:
    """The issue's two targets for ``torchrl/direct``, with the measured value and whether it is met."""
    r, pure = results["torchrl/direct"], results["pure-torch"]
    rate, ratio = r["transitions_per_s"], r["ms"] / pure["ms"]
    rate_goal = f">= {TARGETS['transitions_per_s']:.0e} on 1 thread"
    if threads != 1:
        rate_goal += f" (this run: {threads} threads)"
    return [
        {"impl": "torchrl/direct", "target": "transitions/s", "value": rate, "goal": rate_goal,
         "met": bool(rate >= TARGETS["transitions_per_s"])},
        {"impl": "torchrl/direct", "target": "time / pure-torch", "value": ratio,
         "goal": f"<= {TARGETS['vs_pure']:g}", "met": bool(ratio <= TARGETS["vs_pure"])},
    ]


def table(report: dict) -> str:
    s = report["setting"]
    lines = ["| work | implementation | ms | CPU ms | transitions/s | vs pure-torch |", "|---|---|---|---|---|---|"]
    for label, key in ((f"meta-iteration (K={s['K']})", "results"), ("sampling only (1 batch)", "sampling")):
        block = report[key]
        pure = block.get("pure-torch")
        for impl, r in block.items():
            ratio = f"{r['ms'] / pure['ms']:.2f}×" if pure else ""
            lines.append(f"| {label} | {impl} | {r['ms']:.1f} | {r['cpu_ms']:.1f} | "
                         f"{_fmt_rate(r['transitions_per_s'])} | {ratio} |")
    for act in LOOP_ACTIVATIONS:
        w = report.get(_loop_key(act))
        if w:
            policy = "" if act == "tanh" else f" policy.activation={act}"
            lines.append(f"| whole train() loop, {w['iterations']} iterations (per iteration) | experiment=point_nav"
                         f"{policy} (peers' estimator); evaluation {w['evaluation_s']:.1f} s and final outputs "
                         f"{w['finish_s']:.1f} s apart | {w['ms']:.1f} | | {_fmt_rate(w['transitions_per_s'])} | |")
    f = report["floor"]
    lines.append(f"| meta-iteration (K={s['K']}) | matmul floor ({f['gflops']:.0f} GFLOP/s) | {f['ms']:.1f} | | "
                 f"{_fmt_rate(f['transitions_per_s'])} | |")
    q = report["quoted"]
    lines.append(f"| whole pipeline | {q['name']}, quoted (not measured here) | | | "
                 f"~{_fmt_rate(q['transitions_per_s'])} | |")
    return "\n".join(lines)


def plot(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = report["setting"]
    fig, ax = plt.subplots(figsize=(9, 4.5))
    names = list(report["results"])
    rates = [report["results"][n]["transitions_per_s"] for n in names]
    bars = ax.bar(range(len(names)), rates, color=[COLORS[n] for n in names])
    q = report["quoted"]
    ax.bar([len(names)], [q["transitions_per_s"]], color="lightgrey", hatch="//", edgecolor="grey")
    for b, v in zip(list(bars) + [ax.patches[-1]], rates + [q["transitions_per_s"]]):
        ax.annotate(_fmt_rate(v), (b.get_x() + b.get_width() / 2, v), ha="center", va="bottom", fontsize=8)
    ax.axhline(TARGETS["transitions_per_s"], color="k", ls="--", lw=0.8, label="target for torchrl/direct (1M/s)")
    ax.axhline(report["floor"]["transitions_per_s"], color="grey", ls=":", lw=1.0, label="matmul floor")
    labels = [n.replace("+", "\n+") for n in names] + ["pytorch-maml-rl\n(quoted, measured\nearlier, not here)"]
    ax.set_xticks(range(len(labels)), labels, fontsize=8)
    ax.set_yscale("log")
    ax.set_ylim(min(rates + [q["transitions_per_s"]]) / 3, 3 * max(rates + [TARGETS["transitions_per_s"]]))
    ax.set(ylabel="transitions / s (median)",
           title=f"MEMRL meta-iteration on 2-D point navigation: B={s['B']}, D={s['D']}, H={s['H']}, K={s['K']}")
    ax.legend(fontsize=8)
    fig.suptitle(f"{report['machine']['cpu']}, {report['threads']} thread(s)"
                 f"{'; quick mode' if report['quick'] else ''}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def notes(report: dict) -> list[str]:
    """What the numbers say, computed from them: where the time goes and whether the rate target is reachable."""
    s, res, smp, f = report["setting"], report["results"], report["sampling"], report["floor"]
    pure, direct = res["pure-torch"], res["torchrl/direct"]
    out = ["Every timed meta-iteration starts from the same initial w (restored before it, outside the timing), so "
           "all repeats do the same work."]
    drift = report.get("drift")
    if drift:
        path = ", ".join(f"{d['max_abs_w']:.3g}" if d["finite"] else "non-finite" for d in drift)
        out.append(f"Without that reset, max |w| after each of {len(drift)} successive meta-iterations (pure-torch, "
                   f"same arithmetic as the project; the step sizes are kept small so that the paper's estimator "
                   f"with no baseline stays finite): {path}. The values are a workload, not a training setting.")
    share = s["K"] * smp["pure-torch"]["ms"] / pure["ms"]
    out.append(f"pure-torch spends about {share:.0%} of its meta-iteration sampling (K = {s['K']} rollouts of "
               f"{smp['pure-torch']['ms']:.1f} ms) and the rest on the K loss forward/backward passes; the batched "
               f"GEMMs alone take {f['ms']:.1f} ms ({f['gflops']:.0f} GFLOP/s).")
    gap, sgap = direct["ms"] - pure["ms"], s["K"] * (smp["torchrl/direct"]["ms"] - smp["pure-torch"]["ms"])
    out.append(f"torchrl/direct is {abs(gap):.1f} ms per meta-iteration {'slower' if gap >= 0 else 'faster'} than "
               f"pure-torch; its sampling is {abs(sgap):.1f} ms {'slower' if sgap >= 0 else 'faster'} (K × the "
               f"sampling-only difference).")
    if "torchrl/direct+linear-baseline+normalized" in res:
        lin = res["torchrl/direct+linear-baseline+normalized"]["ms"] - direct["ms"]
        out.append(f"The linear baseline and advantage normalisation add {lin:.1f} ms per meta-iteration "
                   f"({lin / s['K']:.1f} ms per inner step) over torchrl/direct.")
    for impl in VARIANTS:
        if impl in res:
            out.append(f"{impl} takes {res[impl]['ms'] / pure['ms']:.2f}× pure-torch's time "
                       f"({res[impl]['ms']:.1f} against {pure['ms']:.1f} ms per meta-iteration).")
    goal = TARGETS["transitions_per_s"]
    if pure["transitions_per_s"] < goal:
        out.append(f"The pure-torch loop, which does only the algorithm's arithmetic, itself reaches "
                   f"{_fmt_rate(pure['transitions_per_s'])} transitions/s, below the {_fmt_rate(goal)}/s target: "
                   f"removing the project's overhead alone cannot meet it at this size on this machine with "
                   f"{report['threads']} thread(s).")
    bad = [i for i, r in {**res, **smp}.items() if not r["finite"]]
    if bad:
        out.append(f"Non-finite parameters after a timed call in: {', '.join(bad)}.")
    return out


def markdown(report: dict) -> str:
    m, s = report["machine"], report["setting"]
    t = ["| backend | target | measured | goal | met |", "|---|---|---|---|---|"]
    for r in report["targets"]:
        v = _fmt_rate(r["value"]) if "transitions" in r["target"] else f"{r['value']:.2f}"
        t.append(f"| {r['impl']} | {r['target']} | {v} | {r['goal']} | {'yes' if r['met'] else 'no'} |")
    extra = "\n".join(f"- {n}" for n in notes(report))
    return f"""# Throughput of MEMRL on MAML's 2-D point navigation

Command: `{report['command']}` (commit {report.get('commit', 'unknown')}){' (quick mode: small sizes, few repeats)'
                                                                            if report['quick'] else ''}

Machine: {m['cpu']}, {m['cpu_count']} cores, {m['platform']}; torch {m['torch']}, torchrl {m['torchrl']},
tensordict {m['tensordict']}; `torch.set_num_threads({report['threads']})`; glibc keeps freed memory for reuse
(`memrl_trl.allocator.keep_freed_memory`, train()'s default) in every row: {report.get('keep_freed_memory', False)}.
Load average {m['loadavg_start'][0]:.1f}
at the start, {report['loadavg_end'][0]:.1f} at the end: on a shared machine read the ratios, measured interleaved
in one run, before the absolute numbers. Medians of wall-clock time over {s['repeats']} interleaved repeats; "CPU ms"
is the median process CPU time (with one thread, what the wall time would be on an idle core).

B = {s['B']} tasks × D = {s['D']} trajectories × H = {s['H']} steps, K = {s['K']} inner steps; Gaussian MLP
{s['width']}×{s['depth']} tanh with a learned state-independent σ; baseline "none" unless named. One meta-iteration
samples K·B·D·H = {s['transitions_per_iteration']:,} transitions; a sampling-only row is one batch of B·D·H. β =
{s['beta']:g}, λ = {s['lam']:g}, α = {s['alpha']:g}, γ = {s['gamma']:g}: they set the arithmetic, not the speed.

{table(report)}

pytorch-maml-rl's row is a constant quoted in this report ({report['quoted']['source']}); every other row was
measured by this run.

Targets:

{chr(10).join(t)}

Notes:

{extra}

![throughput](point_nav.png)
"""


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small B and D, few repeats (seconds)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    p.add_argument("--K", type=int, default=2, help="inner steps per meta-iteration (default 2)")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads for the run (default 1)")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--malloc", choices=("keep", "system"), default="keep",
                   help="keep (default): memrl_trl.allocator.keep_freed_memory() for every row, as train() applies "
                        "it by default; system: glibc's own malloc for every row (keep_freed_memory=false)")
    p.add_argument("--loop-iterations", type=int, default=20,
                   help="meta-iterations of each whole train() run (default 20; 3 runs)")
    args = p.parse_args(argv)
    if args.K < 1:
        p.error(f"--K must be >= 1; got {args.K}")
    torch.set_num_threads(args.threads)
    # process-wide and not undone, so set once before any row: every row then runs with the same malloc
    keep_memory = args.malloc == "keep" and keep_freed_memory()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    B, D, reps = (4, 5, args.repeats or 3) if args.quick else (20, 20, args.repeats or 11)
    K = args.K
    cli = argv if argv is not None else sys.argv[1:]
    report = {"command": " ".join(["python", "benchmarks/point_nav.py", *cli]), "commit": scaling.commit(),
              "quick": args.quick,
              "threads": args.threads, "keep_freed_memory": keep_memory, "machine": _machine(),
              "setting": {"B": B, "D": D, "H": H, "K": K, "width": WIDTH, "depth": DEPTH, "repeats": reps,
                          "transitions_per_iteration": K * B * D * H, **HYPER},
              "quoted": PYTORCH_MAML_RL}
    print(f"meta-iterations: B={B}, D={D}, H={H}, K={K}, {reps} repeats ...", flush=True)
    report["results"] = time_calls({i: build(i, B, D, K) for i in IMPLS}, reps, K * B * D * H)
    print("sampling only ...", flush=True)
    report["sampling"] = time_calls({i: build_sampling(i, B, D) for i in SAMPLING}, reps, B * D * H)
    iterations = 3 if args.quick else args.loop_iterations
    print(f"whole train() loop: {iterations} iterations ...", flush=True)
    report.update(whole_loops(B, D, K, iterations, 1 if args.quick else 3, keep_memory))
    report["floor"] = matmul_floor(B, D, K)
    report["drift"] = parameter_drift(B, D, K)
    pure = report["results"]["pure-torch"]["ms"]
    report["ratios"] = {i: r["ms"] / pure for i, r in report["results"].items()}
    report["sampling_ratios"] = {i: r["ms"] / report["sampling"]["pure-torch"]["ms"]
                                 for i, r in report["sampling"].items()}
    report["targets"] = _targets(report["results"], args.threads)
    report["loadavg_end"] = list(os.getloadavg())
    print(table(report))
    print()
    for r in report["targets"]:
        print(f"{r['impl']:>16s}  {r['target']:<20s} {r['value']:>12.4g}  goal {r['goal']:<26s} "
              f"{'met' if r['met'] else 'MISSED'}")
    for n in notes(report):
        print("-", n)
    (out / "point_nav.json").write_text(compact_json(report) + "\n")
    plot(report, out / "point_nav.png")
    (out / "point_nav.md").write_text(markdown(report))
    print(f"wrote {out / 'point_nav.json'}, point_nav.png and point_nav.md", flush=True)
    return report


if __name__ == "__main__":
    main()
