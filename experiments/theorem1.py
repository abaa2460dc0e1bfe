"""Item 6 of issue 5: Theorem 1 checked with the exact oracle.

    python experiments/theorem1.py       # about an hour on a 2-core machine; every run is cached (resumable)

Theorem 1 of the paper: with λ > L̂ (every J_i L̂-smooth) and α = 1/(2√T), MEMRL's iterates satisfy

    (1/T) Σ_{t<T} ‖∇V(w^t)‖² = O(1/√T) + O(ν²),      V(w) = mean_i V_i(w),  V_i the Moreau envelope of J_i,

where ν is the inner solver's tolerance (‖∇F̃_i(θ̃_i)‖ ≤ ν). This script runs Algorithm 1 with ``exact=true``
(inner and outer gradients from the DP objective, so the only randomness is the meta-batch of B = 2 of the 3
paper tasks) for a range of horizons T, each with its own α, and measures ‖∇V(w^t)‖² exactly: ∇V_i(w) =
λ(θ̂_i(w) - w) with θ̂_i solved to ‖∇F_i‖ ≤ 1e-5 (:func:`memrl_trl.exact.moreau_envelope`).

The setting, and why:

* ``policy=tabular`` (softmax logits per cell): the theorem needs λ > L̂ for the whole run. With the paper's MLP
  the curvature of J_i grows as the policy sharpens, and accurate inner solves diverge even with λ = 10 or 20;
  the tabular policy's curvature is bounded. λ = 2 as in the paper: the largest eigenvalue of ∇²J_i measured
  along the runs is reported (< 0.2), and an ascent on λ_max from sharp policies found at most 0.92.
* ``env.start=uniform``: from the centre start the exact iterates collapse onto one goal after a long plateau;
  the uniform start keeps all three tasks in play.
* α = η/(2√T) with η = 10. The constant of 1/(2√T) depends on the units of J: scaling every reward by η (and λ
  with it, which leaves θ̂_i unchanged) runs exactly the iterates of α = η/(2√T), with ‖∇V‖² scaled by η². With
  α = c/(2√T) the iterates travel a gradient-flow time c√T/2, and this problem needs about 50 of it to pass
  its initial climb; with the literal c = 1 that is T ≈ 10⁴ before the O(1/√T) regime even starts, so the η = 1
  series (first seed, T ≤ 3000) shows the climb and the η = 10 series the rate.
* The inner solver is plain ascent with β = 1/(λ + L̂) and K large enough that ν alone stops it: ν = 0 means
  ‖∇F̃‖ ≤ 1e-5, the exact inner solution; ν > 0 stops early, which biases θ̃_i towards w (a task whose
  ‖∇J_i(w)‖ ≤ ν does not move at all; ‖∇J_i(w⁰)‖ ≈ 0.16 here).

Along a run, Σ_t α‖∇V(w^t)‖² ≈ V(w^T) - V(w⁰) (the ascent lemma, tested in tests/exact/test_envelope.py), so
(1/T) Σ_t ‖∇V(w^t)‖² ≈ 2(V(w^T) - V(w⁰))/(η√T): once V has nearly converged the average falls as 1/√T.
For T above ``--probes`` the average is estimated from ``--probes`` evenly spaced iterations (exact below).
Writes ``experiments/results/theorem1.{json,md,png}``; each run is cached under ``outputs/experiments/theorem1/``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, RUNS, _single_thread, compose, mean_std, write_result  # noqa: E402

#: ‖∇F‖ tolerance of the "exact" inner solves (the probe's, and the algorithm's when ν = 0)
EXACT_TOL = 1e-5


def step_size(T: int, eta: float) -> float:
    """α = η/(2√T): Theorem 1's 1/(2√T) for rewards scaled by η (see the module docstring)."""
    return eta / (2 * math.sqrt(T))


def overrides(T: int, nu: float, lam: float, smoothness: float, seed: int, eta: float) -> list[str]:
    """The train.py overrides of one run: Algorithm 1 with the exact oracle and α = η/(2√T)."""
    return ["experiment=paper", "policy=tabular", "exact=true", "env.start=uniform", "logger=none", "progress=false",
            f"algo.lam={lam}", f"algo.alpha={step_size(T, eta)}", f"iterations={T}", f"seed={seed}",
            "inner.steps=10000", f"inner.beta={1 / (lam + smoothness)}", f"inner.nu={nu or EXACT_TOL}"]


def _sq_norm(td) -> float:
    return float(sum(v.pow(2).sum() for v in td.values(True, True)))


def run_one(T: int, nu: float, lam: float, smoothness: float, seed: int, probes: int, eta: float,
            curvature_points: int = 2) -> dict:
    """T iterations of MEMRL (exact oracle), with ‖∇V(w^t)‖² measured at up to ``probes`` evenly spaced t and
    λ_max(∇²J_i) at w^t and θ̂_i(w^t) of ``curvature_points`` of them (a full Hessian costs about a second)."""
    from memrl_trl.exact import max_curvature, moreau_envelope
    from memrl_trl.trainer import build

    cfg = compose(overrides(T, nu, lam, smoothness, seed, eta))
    parts = build(cfg)
    algo, oracle, probe = parts.algo, parts.train_sampler, parts.eval_sampler
    probe.set_tasks(parts.eval_tasks)
    at = sorted({round(j * T / probes) for j in range(probes)}) if T > probes else list(range(T))
    probe_t = set(at)
    curvature_at = {at[-1 - j * len(at) // (2 * curvature_points)] for j in range(curvature_points)}
    grad_sq, values, curvature, inner_steps = [], [], [], []
    t0 = time.perf_counter()
    for t in range(T):
        if t in probe_t:
            env = moreau_envelope(probe, algo.w, lam, smoothness, tol=EXACT_TOL)
            grad_sq.append(_sq_norm(env.grad.mean(0)))      # ‖∇V(w^t)‖², ∇V = mean_i λ(θ̂_i - w)
            values.append(float(env.value.mean()))
            if t in curvature_at:
                curvature.append(float(max_curvature(probe, algo.w).max()))
                curvature.append(float(max_curvature(probe, env.theta).max()))
        oracle.set_tasks(parts.tasks.sample(cfg.algo.meta_batch_size, parts.task_rng))
        inner_steps.append(float(algo.step(oracle).adaptation.steps.float().mean()))
    final = moreau_envelope(probe, algo.w, lam, smoothness, tol=EXACT_TOL)
    return {"T": T, "nu": nu, "seed": seed, "eta": eta, "alpha": step_size(T, eta), "probe_t": at,
            "grad_sq": grad_sq, "mean_grad_sq": sum(grad_sq) / len(grad_sq), "V": values,
            "V_final": float(final.value.mean()), "grad_sq_final": _sq_norm(final.grad.mean(0)),
            "max_curvature": max(curvature), "mean_inner_steps": sum(inner_steps) / T,
            "wall_s": time.perf_counter() - t0}


def fit_slope(Ts: list[int], ys: list[float]) -> float:
    """Least-squares slope of log y against log T."""
    x = [math.log(t) for t in Ts]
    y = [math.log(v) for v in ys]
    mx, my = sum(x) / len(x), sum(y) / len(y)
    return sum((a - mx) * (b - my) for a, b in zip(x, y)) / sum((a - mx) ** 2 for a in x)


def _label(eta: float, nu: float) -> str:
    inner = "exact inner solve" if nu == 0 else f"ν = {nu:g}"
    return f"α = {'' if eta == 1 else f'{eta:g}·'}1/(2√T), {inner}"


def plot(series: list[dict], path: Path, lam: float, bound: float) -> None:
    """Left: the theorem's average against T; right: the last iterate's ‖∇V(w^T)‖², where the ν floor shows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_last) = plt.subplots(1, 2, figsize=(11.5, 4.6))
    colors = iter(["C0", "C1", "C2", "C3", "C4", "C5"])
    for ser in series:
        rows, color = ser["rows"], ("0.5" if ser["eta"] == 1 else next(colors))
        Ts, style = [r["T"] for r in rows], ("s--" if ser["eta"] == 1 else "o-")
        ax.loglog(Ts, [r["mean"] for r in rows], style, color=color, label=_label(ser["eta"], ser["nu"]))
        ax.fill_between(Ts, [r["min"] for r in rows], [r["max"] for r in rows], color=color, alpha=0.15)
        ax_last.loglog(Ts, [r["final"] for r in rows], style, color=color, label=_label(ser["eta"], ser["nu"]))
    main, eta = series[0]["rows"], series[0]["eta"]
    Ts = [r["T"] for r in main]
    ax.loglog(Ts, [main[-1]["mean"] * math.sqrt(main[-1]["T"] / T) for T in Ts], "k:", lw=1.2, label="∝ 1/√T")
    ax.loglog(Ts, [bound / (eta * math.sqrt(T)) for T in Ts], "k-", lw=0.8,
              label=f"2(J̄* - V(w⁰))/(η√T), η = {eta:g}")
    ax.set_xlabel("T (meta-iterations, each run with its own α)")
    ax.set_ylabel("(1/T) Σ_t ‖∇V(w^t)‖²")
    ax.set_title(f"Theorem 1's average (λ = {lam:g}, B = 2 of 3 tasks; band: min-max over seeds)", fontsize=9)
    ax.legend(fontsize=7)
    ax_last.set_xlabel("T")
    ax_last.set_ylabel("‖∇V(w^T)‖² at the last iterate")
    ax_last.set_title("the last iterate (a run with ν > 0 stalls once every inner solve stops at k = 0)", fontsize=9)
    ax_last.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--T", type=int, nargs="+", default=[100, 300, 1000, 3000, 10000])
    p.add_argument("--eta", type=float, default=10.0, help="α = η/(2√T), i.e. rewards scaled by η")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds of the exact-inner series")
    p.add_argument("--nu", type=float, nargs="*", default=[0.1, 0.15], help="inexact inner tolerances ν")
    p.add_argument("--nu-seeds", type=int, default=2, help="seeds of each ν > 0 series (the first ones)")
    p.add_argument("--long-T", type=int, nargs="*", default=[30000],
                   help="longer runs of the η series, first seed only (the ν floor shows there)")
    p.add_argument("--literal-T", type=int, nargs="*", default=[100, 1000, 3000],
                   help="T's of the η = 1 series (the literal α = 1/(2√T); first seed only); none to skip")
    p.add_argument("--lam", type=float, default=2.0)
    p.add_argument("--smoothness", type=float, default=0.5,
                   help="L̂ used for the inner step 1/(λ + L̂); the measured curvature is reported against it")
    p.add_argument("--probes", type=int, default=200, help="iterations per run at which ‖∇V‖² is measured")
    p.add_argument("--curvature-points", type=int, default=2, help="probes per run where ∇²J is formed")
    p.add_argument("--fresh", action="store_true")
    p.add_argument("--quick", action="store_true", help="T = 4, 8; 1 seed (a smoke test of the script)")
    args = p.parse_args(argv)
    if args.quick:
        args.T, args.seeds, args.nu, args.nu_seeds, args.literal_T = [4, 8], args.seeds[:1], [0.3], 1, [4]
        args.long_T = [16]
        args.eta, args.probes, args.curvature_points = 2.0, 4, 1
    _single_thread()
    name = "theorem1" + ("_quick" if args.quick else "")
    cache = RUNS / name
    cache.mkdir(parents=True, exist_ok=True)
    Ts_eta = args.T + args.long_T
    plan = [(args.eta, 0.0, args.seeds, Ts_eta)]
    plan += [(args.eta, nu, args.seeds[:args.nu_seeds], Ts_eta) for nu in args.nu]
    if args.literal_T:
        plan.append((1.0, 0.0, args.seeds[:1], args.literal_T))

    series, runs = [], []
    for eta, nu, seeds, Ts in plan:
        rows = []
        for T in Ts:
            ys, finals = [], []
            for s in (seeds[:1] if T in args.long_T else seeds):
                f = cache / f"T{T}_eta{eta:g}_nu{nu:g}_lam{args.lam:g}_seed{s}.json"
                if f.exists() and not args.fresh:
                    r = json.loads(f.read_text())
                else:
                    r = run_one(T, nu, args.lam, args.smoothness, s, args.probes, eta, args.curvature_points)
                    f.write_text(json.dumps(r))
                    print(f"  η={eta:g} ν={nu:g} T={T} seed={s}: (1/T)Σ‖∇V‖² = {r['mean_grad_sq']:.3e}, "
                          f"V {r['V'][0]:.2f} -> {r['V_final']:.2f}, max λ_max(∇²J) = {r['max_curvature']:.3f} "
                          f"({r['wall_s']:.0f} s)", flush=True)
                runs.append(r)
                ys.append(r["mean_grad_sq"])
                finals.append(r["grad_sq_final"])
            m, sd = mean_std(ys)
            rows.append({"T": T, "mean": m, "std": sd, "min": min(ys), "max": max(ys), "seeds": len(ys),
                         "final": mean_std(finals)[0]})
        # the O(1/√T) regime starts once the runs are past MEMRL's initial climb: the slope of the last 3 T's
        slope = fit_slope([r["T"] for r in rows[-3:]], [r["mean"] for r in rows[-3:]]) if len(rows) >= 3 else None
        series.append({"eta": eta, "nu": nu, "rows": rows, "slope_last3": slope})

    curv = max(r["max_curvature"] for r in runs)
    # the deterministic part of the bound: Σ_t α‖∇V(w^t)‖² ≤ V(w^T) - V(w⁰) + O(α²) and V_i ≤ J*_i, so
    # (1/T)Σ_t ‖∇V(w^t)‖² ≲ 2(J̄* - V(w⁰))/(η√T) when the meta-batch holds every task
    from memrl_trl.trainer import build

    parts = build(compose(overrides(args.T[0], 0.0, args.lam, args.smoothness, args.seeds[0], args.eta)))
    tabular = parts.eval_env.exact_model(parts.evaluator.gamma)
    j_star = float(tabular.optimal_return(parts.eval_tasks["goal"]).mean())
    bound = 2 * (j_star - runs[0]["V"][0])
    RESULTS.mkdir(parents=True, exist_ok=True)
    plot(series, RESULTS / f"{name}.png", args.lam, bound)
    Ts = sorted({r["T"] for ser in series for r in ser["rows"]})
    lines = [f"### Theorem 1 with the exact oracle (λ = {args.lam:g})", "",
             "`policy=tabular exact=true env.start=uniform`, B = 2 of the 3 paper tasks per iteration, each run "
             "with its own α; ‖∇V(w^t)‖² from inner problems solved to ‖∇F‖ ≤ 1e-5. "
             "(1/T) Σ_t ‖∇V(w^t)‖², mean ± std over seeds:", "",
             "| series | seeds | " + " | ".join(f"T={T}" for T in Ts) + " | log-log slope, last 3 T |",
             "|" + "---|" * (len(Ts) + 3)]
    final_lines = ["| series | " + " | ".join(f"T={T}" for T in Ts) + " |", "|" + "---|" * (len(Ts) + 1)]
    for ser in series:
        by_T = {r["T"]: r for r in ser["rows"]}
        cells = [f"{by_T[T]['mean']:.2e} ± {by_T[T]['std']:.1e}" if T in by_T else "" for T in Ts]
        slope = f"{ser['slope_last3']:.2f}" if ser["slope_last3"] is not None else "-"
        seeds = "/".join(sorted({str(r["seeds"]) for r in ser["rows"]}, reverse=True))
        lines.append(f"| {_label(ser['eta'], ser['nu'])} | {seeds} | " + " | ".join(cells) + f" | {slope} |")
        final_lines.append(f"| {_label(ser['eta'], ser['nu'])} | "
                           + " | ".join(f"{by_T[T]['final']:.2e}" if T in by_T else "" for T in Ts) + " |")
    lines += ["", f"The last iterate, ‖∇V(w^T)‖² (mean over the same seeds; T = {', '.join(map(str, args.long_T))}: "
              "first seed only):", "", *final_lines]
    lines += ["", f"Mean optimal return J̄* = {j_star:.2f} and V(w⁰) = {runs[0]['V'][0]:.2f}: the deterministic "
              f"part of the bound, 2(J̄* - V(w⁰))/(η√T), is {bound / (args.eta * math.sqrt(Ts_eta[-1])):.2e} at "
              f"T = {Ts_eta[-1]} for η = {args.eta:g}.",
              "", f"Largest eigenvalue of ∇²J_i measured at the probed w^t and θ̂_i: {curv:.3f} "
              f"(λ = {args.lam:g}; the inner step uses L̂ = {args.smoothness:g}).",
              "", f"![{name}]({name}.png)"]
    data = {"lam": args.lam, "smoothness": args.smoothness, "probes": args.probes, "max_curvature": curv,
            "J_star_mean": j_star, "V_w0": runs[0]["V"][0],
            "series": series,
            "runs": [{k: v for k, v in r.items() if k not in ("grad_sq", "V", "probe_t")} for r in runs]}
    write_result(name, data, "\n".join(lines))
    return data


if __name__ == "__main__":
    main()
