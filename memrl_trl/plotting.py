"""Figures of a run: return against the inner step k and over meta-iterations (every family), and the grid's
panels after the paper's Figure 1 (navigation maps, per-task reward curves).

Figures are drawn on ``matplotlib.figure.Figure`` objects and written to files, without pyplot, so importing
this module never changes the backend of a notebook or script.
"""

from __future__ import annotations

import matplotlib
from matplotlib.figure import Figure

__all__ = ["navigation_map", "plot_adaptation_curves", "plot_inner_step_curves", "plot_learning_curve",
           "plot_navigation", "plot_reward_curves"]

_COLORS = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]


def _figure(**kwargs) -> Figure:
    return Figure(**kwargs)


def navigation_map(ax, size: int, goals, paths, title: str = "") -> None:
    """Draw the grid, each task's goal (star) and the greedy path of its adapted policy (line)."""
    for i, (goal, path) in enumerate(zip(goals, paths)):
        c = _COLORS[i % len(_COLORS)]
        xs, ys = zip(*path)
        # a small per-task offset keeps overlapping paths visible
        off = 0.08 * (i - (len(goals) - 1) / 2)
        ax.plot([x + off for x in xs], [y + off for y in ys], "-o", color=c, ms=3, lw=1.5,
                label=f"task {i} {tuple(goal)}")
        ax.plot(*goal, marker="*", color=c, ms=16, mec="k")
    ax.plot(*paths[0][0], "ks", ms=8, label="start")
    ax.set_xlim(-size - 0.5, size + 0.5)
    ax.set_ylim(-size - 0.5, size + 0.5)
    ax.set_xticks(range(-size, size + 1))
    ax.set_yticks(range(-size, size + 1))
    ax.grid(True, lw=0.3)
    ax.set_aspect("equal")
    ax.set_title(title)


def plot_navigation(first: dict, last: dict, size: int, path) -> None:
    """Two maps: greedy adapted paths at the first and at the last evaluation (Figure 1, left and middle)."""
    fig = _figure(figsize=(10, 5))
    axes = fig.subplots(1, 2)
    for ax, entry in zip(axes, (first, last)):
        navigation_map(ax, size, entry["goal"], entry["paths"], title=f"adapted policies, t = {entry['iteration']}")
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_reward_curves(history: list[dict], path) -> None:
    """Per-task return of θ̃_i^t against t (Figure 1, right): sampled (mean over D) and exact normalised."""
    its = [h["iteration"] for h in history]
    n = len(history[0]["goal"])
    fig = _figure(figsize=(11, 4))
    ax_s, ax_n = fig.subplots(1, 2)
    for i in range(n):
        c = _COLORS[i % len(_COLORS)]
        label = f"task {i} {tuple(history[0]['goal'][i])}"
        ax_s.plot(its, [h["sampled_adapted_return"][i] for h in history], "-o", color=c, ms=3, label=label)
        ax_s.axhline(history[0]["optimal_return"][i], color=c, ls=":", lw=1)
        ax_n.plot(its, [h["normalized_adapted_return"][i] for h in history], "-o", color=c, ms=3, label=label)
        ax_n.plot(its, [h["normalized_meta_return"][i] for h in history], "--", color=c, lw=1)
    ax_s.set(xlabel="iteration t", ylabel="return of θ̃_i (mean over D trajectories)",
             title="sampled adapted return (dotted: J*)")
    ax_n.set(xlabel="iteration t", ylabel="J_i / J*_i", title="exact normalized return (dashed: meta-policy w)",
             ylim=(0, 1.05))
    ax_n.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_adaptation_curves(curves: dict, path, K: int | None = None, title: str = "",
                           metric: str = "normalized_return") -> None:
    """Return against inner steps k, one line per starting point / method.

    Args:
        curves: label -> a dict with ``steps``, ``<metric>_mean`` and optionally a band, either ``ci95``
            (``[low, high]`` lists) or ``<metric>_std_over_repeats`` (± one std).
        path: the PNG to write.
        K: the inner steps used in training, marked by a vertical line.
        metric: ``normalized_return`` (exact, J_i / J*_i) or a sampled return (``sampled_return``,
            ``sampled_undiscounted_return``).
    """
    fig = _figure(figsize=(6.5, 4.2))
    ax = fig.subplots()
    for i, (label, c) in enumerate(curves.items()):
        color = _COLORS[i % len(_COLORS)]
        ks, mean = c["steps"], c[f"{metric}_mean"]
        ax.plot(ks, mean, "-o", ms=3, color=color, label=label)
        if "ci95" in c:
            ax.fill_between(ks, c["ci95"][0], c["ci95"][1], color=color, alpha=0.2, lw=0)
        elif f"{metric}_std_over_repeats" in c:
            std = c[f"{metric}_std_over_repeats"]
            ax.fill_between(ks, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)],
                            color=color, alpha=0.2, lw=0)
    if K is not None:
        ax.axvline(K, color="k", ls=":", lw=1, label=f"K = {K} (training)")
    if metric == "normalized_return":
        ax.set(ylabel="exact normalized return J_i(θ^k) / J*_i (mean over goals)", ylim=(0, 1.05))
    else:
        ax.set(ylabel=f"{metric.replace('_', ' ')} (mean over tasks)")
    ax.set(xlabel="inner steps k", title=title)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _curve_metric(entry: dict) -> str:
    curve = entry["curve"]
    return next(k for k in ("normalized_return", "sampled_undiscounted_return", "sampled_return") if k in curve)


def plot_inner_step_curves(first: dict, last: dict, path) -> None:
    """Return against the inner step k of the adaptation, per evaluation task (thin) and mean (thick), at the
    first and the last evaluation. k = 0 is the meta-policy w, k = K the adapted θ̃ (mean over the draws)."""
    if "curve" not in last:
        return
    metric = _curve_metric(last)
    fig = _figure(figsize=(6.5, 4.2))
    ax = fig.subplots()
    for entry, color in ((first, _COLORS[0]), (last, _COLORS[1])):
        ks, rows = entry["curve"]["k"], entry["curve"][metric]       # rows: [k][task]
        for i in range(len(rows[0])):
            ax.plot(ks, [r[i] for r in rows], color=color, lw=0.6, alpha=0.35)
        ax.plot(ks, [sum(r) / len(r) for r in rows], "-o", color=color, ms=3, lw=2,
                label=f"t = {entry['iteration']} (mean over {len(rows[0])} tasks)")
    ax.set(xlabel="inner step k (0: meta-policy w)", ylabel=metric.replace("_", " "),
           title=f"adaptation: {metric.replace('_', ' ')} against k")
    ax.set_xticks(first["curve"]["k"] if len(first["curve"]["k"]) <= 16 else ax.get_xticks())
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_learning_curve(history: list[dict], headline: str, path) -> None:
    """The evaluation's mean adapted and meta returns over tasks against the meta-iteration t, with the 95% CI
    of the adapted return where the evaluator gives one."""
    meta = headline.replace("adapted", "meta")
    its = [h["iteration"] for h in history]
    fig = _figure(figsize=(6.5, 4.2))
    ax = fig.subplots()
    ax.plot(its, [h["mean"][headline] for h in history], "-o", ms=3, color=_COLORS[0], label="adapted θ̃")
    band = [h["mean"].get(headline + "_ci95") for h in history]
    if all(b is not None for b in band):
        ax.fill_between(its, [b[0] for b in band], [b[1] for b in band], color=_COLORS[0], alpha=0.2, lw=0)
    if all(meta in h["mean"] for h in history):
        ax.plot(its, [h["mean"][meta] for h in history], "--", color=_COLORS[1], label="meta-policy w")
    ax.set(xlabel="meta-iteration t", ylabel=f"{headline.replace('_', ' ')} (mean over tasks)")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
