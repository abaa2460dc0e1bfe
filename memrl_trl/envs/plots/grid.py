"""The navigation grid's figures, after the paper's Figure 1: greedy adapted paths on the grid (left and middle
panels) and per-task reward curves (right panel). They need the exact evaluator's entries (``paths``,
``optimal_return``, ``normalized_*``)."""

from __future__ import annotations

from pathlib import Path

from memrl_trl.plotting import COLORS, new_figure, save_figure

__all__ = ["navigation_map", "plot_navigation", "plot_reward_curves", "plot_run"]


def plot_run(history: list[dict], figures: Path, size: int) -> None:
    """``navigation.png`` and ``reward_curves.png`` of a run on a grid of half-width ``size``; nothing when the
    history has no greedy paths (the sampled evaluator)."""
    if "paths" not in history[0]:
        return
    plot_navigation(history[0], history[-1], size, figures / "navigation.png")
    plot_reward_curves(history, figures / "reward_curves.png")


def navigation_map(ax, size: int, goals, paths, title: str = "") -> None:
    """Draw the grid, each task's goal (star) and the greedy path of its adapted policy (line)."""
    for i, (goal, path) in enumerate(zip(goals, paths)):
        c = COLORS[i % len(COLORS)]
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
    fig = new_figure(figsize=(10, 5))
    axes = fig.subplots(1, 2)
    for ax, entry in zip(axes, (first, last)):
        navigation_map(ax, size, entry["goal"], entry["paths"], title=f"adapted policies, t = {entry['iteration']}")
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    save_figure(fig, path)


def plot_reward_curves(history: list[dict], path) -> None:
    """Per-task return of θ̃_i^t against t (Figure 1, right): sampled (mean over D) and exact normalised."""
    its = [h["iteration"] for h in history]
    n = len(history[0]["goal"])
    fig = new_figure(figsize=(11, 4))
    ax_s, ax_n = fig.subplots(1, 2)
    for i in range(n):
        c = COLORS[i % len(COLORS)]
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
    save_figure(fig, path)
