"""Sampling throughput on HalfCheetah-Vel: the project's pipeline against a bare gymnasium vector env, and one MEMRL
meta-iteration at the ``cheetah_vel`` preset.

Three implementations draw one batch of N = B·D episodes of H = 100 steps (B·D·H transitions), measured in one run,
alternating (so that the load of a shared machine hits both alike):

* ``raw`` — ``gymnasium.vector.SyncVectorEnv`` of N ``HalfCheetah-v5`` envs (autoreset disabled), reset once per
  batch, then H steps; at each step a plain torch MLP (17 → 64 → 64 → 6, tanh, under ``torch.no_grad``) runs on
  all N observations at once, Gaussian noise is added and the actions go to the env as one numpy array. Nothing
  else: no TensorDicts, no task parameters, no stored trajectories. The floor the pipeline is held to.
* ``pipeline`` — ``TrajectorySampler(HalfCheetahVelEnv(B, D, H), make_gaussian_policy(...), backend="collector")
  .sample(theta)`` with task-stacked parameters θ ``[B]`` (``TensorDict.from_module(policy)`` expanded to the B
  tasks, as MEMRL's inner loop passes them): TorchRL's ``Collector`` over the ``[B, D]`` env, the task-batched
  policy, and the ``[B, D, H]`` TensorDict of the batch. The env's default simulator (``env.simulator=auto``:
  one ``mujoco.rollout`` call per step for all sub-envs, observations and rewards computed from the physics states).
* ``pipeline_gymnasium`` — the same pipeline with ``simulator="gymnasium"``: each step through the vector env's
  ``step``, i.e. every sub-env's own Python ``step``, as the raw loop does.

Both drive the simulator with the same actions' distribution — the raw MLP has the pipeline policy's initial
weights, σ = 1, and the simulator receives clip(a / 10, -1, 1) on both sides (the preset's ``action_scale``) —
because MuJoCo's step time depends on the states visited (contacts), so a different policy would change the
simulator's share, not the pipeline's overhead. Time spent simulating (the gymnasium vector env's ``step`` and
``reset``, and the env's rollout step) is recorded on every side (the "sim" columns), which splits each batch into
simulator and everything else.

Sizes: 10 × 10 × 100 (the preset) and 40 × 20 × 100 (the peers' meta-batch). Target: pipeline ≥ 0.8× raw
transitions/s (≤ 25 % overhead).

The meta-iteration row composes ``experiment=cheetah_vel`` as ``python train.py experiment=cheetah_vel`` would,
builds it with :func:`memrl_trl.trainer.build`, sets one meta-batch of tasks and times ``algo.step(train_sampler)``
(MEMRL: K = 3 inner steps, each on a fresh batch, plus the linear baseline fits and the loss passes), starting every
repeat from the same w.

Usage::

    python benchmarks/cheetah_sampling.py            # both sizes and the meta-iteration, a few minutes on 2 cores
    python benchmarks/cheetah_sampling.py --quick    # 2 × 2 × H = 10, 3 repeats, seconds (the test runs it)

It prints a table and writes ``cheetah_sampling.json`` and ``cheetah_sampling.md`` under ``--out`` (default
``benchmarks/results``; ``--quick`` defaults to a temporary directory). Wall-clock medians are the headline numbers;
CPU-time medians are recorded too, since on a shared machine they are less disturbed by other processes.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from benchmarks import throughput  # noqa: E402
from memrl_trl.adaptation.sampling import TrajectorySampler  # noqa: E402
from memrl_trl.cli import compose_config  # noqa: E402
from memrl_trl.envs.locomotion import HalfCheetahVelEnv, quiet_mujoco  # noqa: E402
from memrl_trl.modules.gaussian import make_gaussian_policy  # noqa: E402
from memrl_trl.rundir import compact_json  # noqa: E402

OBS, ACT, WIDTH, DEPTH = 17, 6, 64, 2
ACTION_SCALE, INIT_STD = 10.0, 1.0
TARGET_RATIO = 0.8
IMPLS = ("raw", "pipeline", "pipeline_gymnasium")
PIPELINES = ("pipeline", "pipeline_gymnasium")
#: (B, D, H) per mode
SIZES = {"full": ((10, 10, 100), (40, 20, 100)), "quick": ((2, 2, 10),)}
#: the meta-iteration's overrides on top of experiment=cheetah_vel, per mode
META_OVERRIDES = {"full": [], "quick": ["algo.meta_batch_size=2", "env.num_trajectories=2", "env.horizon=10",
                                       "tasks.num_eval_tasks=2"]}


class SimTimer:
    """Wraps a gymnasium vector env's ``step`` and ``reset`` (instance attributes), and a ``MujocoTaskEnv``'s
    rollout step when given, and adds up the time inside them."""

    def __init__(self, vec, env=None):
        self.seconds = 0.0
        for name in ("step", "reset"):
            setattr(vec, name, self._timed(getattr(vec, name)))
        if env is not None and env.simulator == "rollout":
            env._rollout_step = self._timed(env._rollout_step)

    def _timed(self, fn):
        def call(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return call


def _policy():
    """The preset's policy (conf/policy/gaussian_mlp.yaml) for HalfCheetah's 17-d observation and 6-d action."""
    return make_gaussian_policy(obs_dim=OBS, action_dim=ACT, hidden=WIDTH, depth=DEPTH, activation="tanh",
                                init_std=INIT_STD, distribution="normal", seed=0)


def _velocities(B: int) -> dict:
    return {"velocity": torch.linspace(0.0, 2.0, B)}


class Raw:
    """N = B·D bare ``HalfCheetah-v5`` envs in one ``SyncVectorEnv`` and a plain MLP evaluated on all N at once."""

    def __init__(self, B: int, D: int, H: int, policy):
        quiet_mujoco()
        self.N, self.H = B * D, H
        make = partial(gymnasium.make, "HalfCheetah-v5", disable_env_checker=True)
        self.vec = gymnasium.vector.SyncVectorEnv([make] * self.N,
                                                  autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED)
        self.timer = SimTimer(self.vec)
        layers = []
        for n_in, n_out in zip([OBS] + [WIDTH] * DEPTH, [WIDTH] * DEPTH):
            layers += [torch.nn.Linear(n_in, n_out), torch.nn.Tanh()]
        self.net = torch.nn.Sequential(*layers, torch.nn.Linear(WIDTH, ACT))
        # the pipeline policy's initial mean weights: the simulator sees the same actions' distribution
        self.net.load_state_dict(policy.module[0].module.mean.net.state_dict())
        self.std = float(policy.module[0].module._std().detach()[0])
        self.rng = np.random.default_rng(0)

    @torch.no_grad()
    def run(self) -> int:
        """One batch: reset all N envs, H steps; returns the transitions it made (N·H)."""
        obs, _ = self.vec.reset(seed=self.rng.integers(2**31 - 1, size=self.N).tolist())
        for _ in range(self.H):
            loc = self.net(torch.from_numpy(obs).to(torch.float32))
            action = loc + self.std * torch.randn_like(loc)
            obs, reward, terminated, truncated, _ = self.vec.step((action / ACTION_SCALE).clamp_(-1.0, 1.0).numpy())
        return self.N * self.H

    def close(self) -> None:
        self.vec.close()


class Pipeline:
    """``TrajectorySampler(HalfCheetahVelEnv(B, D, H), policy, backend="collector").sample(theta)``, θ ``[B]``."""

    def __init__(self, B: int, D: int, H: int, policy, simulator: str = "auto"):
        self.env = HalfCheetahVelEnv(num_tasks=B, num_trajectories=D, horizon=H, action_scale=ACTION_SCALE,
                                     ctrl_cost_weight=0.05, seed=0, simulator=simulator)
        self.timer = SimTimer(self.env._vec, self.env)
        self.sampler = TrajectorySampler(self.env, policy, backend="collector")
        self.sampler.set_tasks(_velocities(B))
        # task-stacked θ as MEMRL's first inner step passes it (w expanded to the B tasks)
        self.theta = TensorDict.from_module(policy).data.expand(B).clone()
        self.batch = None

    def run(self) -> int:
        self.batch = self.sampler.sample(self.theta)
        return self.batch.numel()

    def describe(self) -> dict:
        """Shape, keys and finiteness of the last batch (outside the timing)."""
        b = self.batch
        reward = b.get(("next", "reward"))
        return {"batch_size": list(b.batch_size), "observation_shape": list(b.get("observation").shape),
                "action_shape": list(b.get("action").shape), "reward_shape": list(reward.shape),
                "reward_finite": bool(torch.isfinite(reward).all()), "reward_mean": float(reward.mean()),
                "truncated_at_last_step": bool(b.get(("next", "truncated"))[..., -1, :].all()),
                "keys": sorted("/".join(k) if isinstance(k, tuple) else k
                               for k in b.keys(include_nested=True, leaves_only=True))}

    def close(self) -> None:
        self.sampler.close()
        self.env.close()


def _summary(wall: list[float], cpu: list[float], sim: list[float], transitions: int) -> dict:
    med = statistics.median(wall)
    cpu_med = statistics.median(cpu)
    return {"ms": 1e3 * med, "cpu_ms": 1e3 * cpu_med, "sim_ms": 1e3 * statistics.median(sim),
            "non_sim_ms": 1e3 * statistics.median(w - s for w, s in zip(wall, sim)),
            "transitions_per_s": transitions / med, "cpu_transitions_per_s": transitions / cpu_med,
            "repeats": len(wall), "ms_all": [round(1e3 * t, 2) for t in wall]}


def time_size(B: int, D: int, H: int, repeats: int) -> dict:
    """Medians of ``raw`` and ``pipeline`` at [B, D, H], alternating (rotating the order), after one warm-up each."""
    policy = _policy()
    built = {"raw": Raw(B, D, H, policy), "pipeline": Pipeline(B, D, H, policy),
             "pipeline_gymnasium": Pipeline(B, D, H, policy, simulator="gymnasium")}
    transitions = B * D * H
    for impl in IMPLS:
        made = built[impl].run()                           # warm-up: first-call allocations, lazy inits
        assert made == transitions, (impl, made, transitions)
    wall = {i: [] for i in IMPLS}
    cpu = {i: [] for i in IMPLS}
    sim = {i: [] for i in IMPLS}
    for r in range(repeats):
        for impl in IMPLS[r % len(IMPLS):] + IMPLS[:r % len(IMPLS)]:
            bench = built[impl]
            bench.timer.seconds = 0.0
            c0, t0 = time.process_time(), time.perf_counter()
            bench.run()
            wall[impl].append(time.perf_counter() - t0)
            cpu[impl].append(time.process_time() - c0)
            sim[impl].append(bench.timer.seconds)
    out = {"B": B, "D": D, "H": H, "envs": B * D, "transitions_per_batch": transitions,
           **{i: _summary(wall[i], cpu[i], sim[i], transitions) for i in IMPLS}}
    out["batch"] = built["pipeline"].describe()
    for bench in built.values():
        bench.close()
    raw, pipe = out["raw"], out["pipeline"]
    out["ratio"] = pipe["transitions_per_s"] / raw["transitions_per_s"]
    out["cpu_ratio"] = pipe["cpu_transitions_per_s"] / raw["cpu_transitions_per_s"]
    gym = out["pipeline_gymnasium"]
    out["gymnasium_ratio"] = gym["transitions_per_s"] / raw["transitions_per_s"]
    out["gymnasium_cpu_ratio"] = gym["cpu_transitions_per_s"] / raw["cpu_transitions_per_s"]
    # per batch, time outside the simulator beyond what the raw loop spends there, as a share of the pipeline's
    out["overhead_share"] = (pipe["non_sim_ms"] - raw["non_sim_ms"]) / pipe["ms"]
    return out


def time_meta_iteration(extra: list[str], repeats: int) -> dict:
    """Median wall time of ``algo.step(train_sampler)`` at ``experiment=cheetah_vel`` (+ ``extra`` overrides),
    each repeat from the same w (and meta-optimizer state), after one warm-up."""
    from memrl_trl.trainer import build

    overrides = ["experiment=cheetah_vel", "progress=false", *extra]
    cfg = compose_config(*overrides)
    parts = build(cfg)
    torch.set_num_threads(1)                          # build() applies cfg.num_threads; keep the benchmark's
    algo, sampler, env = parts.algo, parts.train_sampler, parts.train_env
    sampler.set_tasks(parts.tasks.sample(algo.meta_batch_size, generator=parts.task_rng))
    timer = SimTimer(env._vec, env)
    calls = [0]
    sample = sampler.sample

    def counted(*args, **kwargs):
        calls[0] += 1
        return sample(*args, **kwargs)

    sampler.sample = counted
    w0 = algo.state_dict()
    algo.step(sampler)                                  # warm-up
    wall, cpu, sim, batches, finite = [], [], [], [], True
    for _ in range(repeats):
        algo.load_state_dict(w0)
        calls[0], timer.seconds = 0, 0.0
        c0, t0 = time.process_time(), time.perf_counter()
        algo.step(sampler)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        sim.append(timer.seconds)
        batches.append(calls[0])
        finite &= all(bool(torch.isfinite(p).all()) for p in algo.w.values(True, True))
    parts.close()
    B, (_, D), H = algo.meta_batch_size, env.batch_size, env.horizon
    per_batch = B * D * H
    med = statistics.median(wall)
    return {"overrides": overrides, "algo": type(algo).__name__, "B": B, "D": D, "H": H,
            "K": int(cfg.inner.steps), "batches": batches[0], "transitions": batches[0] * per_batch,
            "ms": 1e3 * med, "cpu_ms": 1e3 * statistics.median(cpu), "sim_ms": 1e3 * statistics.median(sim),
            "sim_share": statistics.median(s / w for s, w in zip(sim, wall)),
            "transitions_per_s": batches[0] * per_batch / med, "repeats": repeats, "finite": finite,
            "ms_all": [round(1e3 * t, 1) for t in wall]}


def _fmt_rate(x: float) -> str:
    return f"{x / 1e3:.1f}k"


def table(report: dict) -> str:
    lines = ["| size B×D×H | implementation | ms / batch | CPU ms | sim ms | other ms | transitions/s | "
             "pipeline / raw (wall, CPU) |", "|---|---|---|---|---|---|---|---|"]
    for key, s in report["sizes"].items():
        for impl in IMPLS:
            r = s[impl]
            ratio = {"pipeline": f"{s['ratio']:.2f}×, {s['cpu_ratio']:.2f}×",
                     "pipeline_gymnasium": f"{s['gymnasium_ratio']:.2f}×, {s['gymnasium_cpu_ratio']:.2f}×"
                     }.get(impl, "")
            lines.append(f"| {key} | {impl} | {r['ms']:.0f} | {r['cpu_ms']:.0f} | {r['sim_ms']:.0f} | "
                         f"{r['non_sim_ms']:.0f} | {_fmt_rate(r['transitions_per_s'])} | {ratio} |")
    m = report["meta_iteration"]
    lines.append(f"| {m['B']}×{m['D']}×{m['H']}, {m['batches']} batches | MEMRL meta-iteration (K={m['K']}) | "
                 f"{m['ms']:.0f} | {m['cpu_ms']:.0f} | {m['sim_ms']:.0f} | {m['ms'] - m['sim_ms']:.0f} | "
                 f"{_fmt_rate(m['transitions_per_s'])} | |")
    return "\n".join(lines)


def notes(report: dict) -> list[str]:
    """What the numbers say, computed from them."""
    out = []
    for key, s in report["sizes"].items():
        raw, pipe = s["raw"], s["pipeline"]
        out.append(f"{key}: the pipeline makes {s['ratio']:.2f}× the raw loop's transitions/s "
                   f"({s['cpu_ratio']:.2f}× in CPU time; {s['gymnasium_ratio']:.2f}× with simulator=gymnasium); "
                   "the simulator takes "
                   f"{pipe['sim_ms'] / pipe['ms']:.0%} of the pipeline's batch and {raw['sim_ms'] / raw['ms']:.0%} "
                   f"of the raw one's; outside it the pipeline spends {pipe['non_sim_ms']:.0f} ms per batch "
                   f"({1e3 * pipe['non_sim_ms'] / s['H']:.0f} µs per step) against the raw loop's "
                   f"{raw['non_sim_ms']:.0f} ms, {s['overhead_share']:.0%} of the pipeline's time.")
    m = report["meta_iteration"]
    rest = m["ms"] - m["sim_ms"]
    out.append(f"One MEMRL meta-iteration at `{' '.join(m['overrides'])}` ({m['B']} tasks × {m['D']} trajectories "
               f"× H = {m['H']}, "
               f"K = {m['K']}: {m['batches']} batches, {m['transitions']:,} transitions) takes {m['ms'] / 1e3:.2f} s; "
               f"{m['sim_share']:.0%} of it inside the simulator, {rest / 1e3:.2f} s elsewhere (the policy, the "
               f"Collector and TensorDicts, the linear baseline fits and the K loss forward/backward passes).")
    return out


def markdown(report: dict) -> str:
    m = report["machine"]
    t = ["| size | pipeline / raw transitions/s | goal | met |", "|---|---|---|---|"]
    for r in report["targets"]:
        t.append(f"| {r['size']} | {r['ratio']:.2f} (CPU time: {r['cpu_ratio']:.2f}) | {r['goal']} | "
                 f"{'yes' if r['met'] else 'no'} |")
    extra = "\n".join(f"- {n}" for n in notes(report))
    reps = ", ".join(f"{k}: {s['raw']['repeats']}" for k, s in report["sizes"].items())
    return f"""# Sampling throughput on HalfCheetah-Vel: the pipeline against a bare gymnasium vector env

Command: `{report['command']}`{' (quick mode: tiny sizes, few repeats)' if report['quick'] else ''}
Commit: {report['commit']}

Machine: {m['cpu']}, {m['cpu_count']} cores, {m['platform']}; torch {m['torch']}, torchrl {m['torchrl']},
tensordict {m['tensordict']}, gymnasium {m['gymnasium']}; `torch.set_num_threads({report['threads']})`. The run was on
a shared {m['cpu_count']}-core machine (other jobs running; load average {m['loadavg_start'][0]:.1f} at the start,
{report['loadavg_end'][0]:.1f} at the end): the absolute rates move with the load, the ratios much less, since both
sides were measured alternately in the same run and see the same load. Medians of wall-clock time over interleaved
repeats ({reps}), after one warm-up each; "CPU ms" is the median process CPU time.

`raw`: one gymnasium `SyncVectorEnv` of B·D `HalfCheetah-v5` envs (autoreset disabled), reset once per batch, then
H steps of a plain torch MLP 17→64→64→6 tanh + Gaussian noise on all observations at once. `pipeline`:
`TrajectorySampler(HalfCheetahVelEnv(B, D, H), make_gaussian_policy(...), backend="collector").sample(theta)` with
task-stacked θ [B], returning the [B, D, H] TensorDict, with the env's default simulator (one `mujoco.rollout`
call per step for all sub-envs); `pipeline_gymnasium`: the same with `env.simulator=gymnasium` (every sub-env's
gymnasium `step`, as the raw loop). All send the simulator clip((μ + σε) / 10, -1, 1) with the same initial MLP
weights and σ = 1. "sim ms" is the time inside the simulator (the vector env's `step` and `reset`, or the rollout
step), "other ms" the rest of the batch.

{table(report)}

Target (pipeline ≥ {TARGET_RATIO}× the raw rate, i.e. ≤ 25 % overhead):

{chr(10).join(t)}

Notes:

{extra}
"""


def _targets(sizes: dict) -> list[dict]:
    return [{"size": key, "ratio": s["ratio"], "cpu_ratio": s["cpu_ratio"], "goal": f">= {TARGET_RATIO}",
             "met": bool(s["ratio"] >= TARGET_RATIO)} for key, s in sizes.items()]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="2 × 2 × H = 10, 3 repeats (seconds)")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/results; --quick: a temp folder)")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads for the run (default 1)")
    p.add_argument("--repeats", type=int, default=None, help="repeats per size (default 7; --quick: 3)")
    p.add_argument("--meta-repeats", type=int, default=None, help="meta-iteration repeats (default 3)")
    args = p.parse_args(argv)
    mode = "quick" if args.quick else "full"
    torch.set_num_threads(args.threads)
    out = Path(args.out) if args.out else (Path(tempfile.mkdtemp(prefix="cheetah_sampling_")) if args.quick
                                           else ROOT / "benchmarks" / "results")
    out.mkdir(parents=True, exist_ok=True)
    repeats = args.repeats or (3 if args.quick else 7)
    meta_repeats = args.meta_repeats or 3
    if repeats < 1 or meta_repeats < 1:
        p.error(f"--repeats and --meta-repeats must be >= 1; got {repeats}, {meta_repeats}")
    from experiments._common import git_commit

    cli = argv if argv is not None else sys.argv[1:]
    report = {"command": " ".join(["python", "benchmarks/cheetah_sampling.py", *cli]), "quick": args.quick,
              "threads": args.threads, "commit": git_commit(), "machine": throughput._machine(),
              "setting": {"obs_dim": OBS, "action_dim": ACT, "width": WIDTH, "depth": DEPTH,
                          "action_scale": ACTION_SCALE, "init_std": INIT_STD, "repeats": repeats,
                          "meta_repeats": meta_repeats, "target_ratio": TARGET_RATIO},
              "sizes": {}}
    for B, D, H in SIZES[mode]:
        key = f"{B}x{D}x{H}"
        # the large size is 4-8x slower per batch: fewer repeats keep the run within a few minutes
        reps = repeats if B * D <= 100 or args.repeats else max(5, repeats - 2)
        print(f"sampling {key}: {reps} repeats of raw and pipeline, alternating ...", flush=True)
        report["sizes"][key] = time_size(B, D, H, reps)
    print(f"MEMRL meta-iteration (experiment=cheetah_vel {' '.join(META_OVERRIDES[mode])}), "
          f"{meta_repeats} repeats ...", flush=True)
    report["meta_iteration"] = time_meta_iteration(META_OVERRIDES[mode], meta_repeats)
    report["targets"] = _targets(report["sizes"])
    report["loadavg_end"] = list(os.getloadavg())
    assert all(math.isfinite(s["ratio"]) for s in report["sizes"].values())
    print(table(report))
    print()
    for r in report["targets"]:
        print(f"{r['size']:>10s}  pipeline / raw {r['ratio']:.2f} (CPU {r['cpu_ratio']:.2f})  goal {r['goal']}  "
              f"{'met' if r['met'] else 'MISSED'}")
    for n in notes(report):
        print("-", n)
    (out / "cheetah_sampling.json").write_text(compact_json(report) + "\n")
    (out / "cheetah_sampling.md").write_text(markdown(report))
    print(f"wrote {out / 'cheetah_sampling.json'} and cheetah_sampling.md", flush=True)
    return report


if __name__ == "__main__":
    main()
