"""Figures of a run, after the paper's Figure 1: navigation maps and per-task reward curves."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # files only; no display is needed or assumed

import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["navigation_map", "plot_adaptation_curves", "plot_navigation", "plot_reward_curves"]

_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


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
    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    for ax, entry in zip(axes, (first, last)):
        navigation_map(ax, size, entry["goal"], entry["paths"], title=f"adapted policies, t = {entry['iteration']}")
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_reward_curves(history: list[dict], path) -> None:
    """Per-task return of θ̃_i^t against t (Figure 1, right): sampled (mean over D) and exact normalised."""
    its = [h["iteration"] for h in history]
    n = len(history[0]["goal"])
    fig, (ax_s, ax_n) = plt.subplots(1, 2, figsize=(11, 4))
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
    plt.close(fig)


def plot_adaptation_curves(curves: dict, path, K: int | None = None, title: str = "") -> None:
    """Exact normalized return against inner steps k, one line per starting point / method.

    Args:
        curves: label -> a dict with ``steps``, ``normalized_return_mean`` and optionally a band, either
            ``ci95`` (``[low, high]`` lists) or ``normalized_return_std_over_repeats`` (± one std).
        path: the PNG to write.
        K: the inner steps used in training, marked by a vertical line.
    """
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for i, (label, c) in enumerate(curves.items()):
        color = _COLORS[i % len(_COLORS)]
        ks, mean = c["steps"], c["normalized_return_mean"]
        ax.plot(ks, mean, "-o", ms=3, color=color, label=label)
        if "ci95" in c:
            ax.fill_between(ks, c["ci95"][0], c["ci95"][1], color=color, alpha=0.2, lw=0)
        elif "normalized_return_std_over_repeats" in c:
            std = c["normalized_return_std_over_repeats"]
            ax.fill_between(ks, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)],
                            color=color, alpha=0.2, lw=0)
    if K is not None:
        ax.axvline(K, color="k", ls=":", lw=1, label=f"K = {K} (training)")
    ax.set(xlabel="inner steps k", ylabel="exact normalized return J_i(θ^k) / J*_i (mean over goals)",
           ylim=(0, 1.05), title=title)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
