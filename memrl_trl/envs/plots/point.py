"""Point navigation's figures: the first episodes of each evaluation task's adapted policy, with its goal, at the
first and at the last evaluation. They need the sampled evaluator's ``trajectories`` (kept because the env's
``figure_trajectories`` is above 0)."""

from __future__ import annotations

from pathlib import Path

import torch

from memrl_trl.envs.family import FIGURE_TASKS
from memrl_trl.plotting import COLORS, new_figure, save_figure

__all__ = ["plot_run", "plot_trajectories"]


def plot_run(history: list[dict], figures: Path, max_tasks: int = FIGURE_TASKS) -> None:
    """``trajectories.png``: the first episodes of each evaluation task's adapted policy with its goal, at the
    first and at the last evaluation (at most ``max_tasks`` tasks, so the paths stay readable); nothing when the
    history holds no trajectories."""
    entries = [h for h in (history[0], history[-1]) if "trajectories" in h]
    if not entries:
        return
    fig = new_figure(figsize=(5.2 * len(entries), 5))
    axes = fig.subplots(1, len(entries), squeeze=False)[0]
    for ax, entry in zip(axes, entries):
        n = min(max_tasks, len(entry["goal"]))
        plot_trajectories(ax, entry["goal"][:n], entry["trajectories"][:n],
                          title=f"adapted policies (k = K), t = {entry['iteration']}")
    save_figure(fig, figures / "trajectories.png")


def plot_trajectories(ax, goals, trajectories, title: str = "") -> None:
    """Draw trajectories of (adapted) policies with their goals on a matplotlib ``Axes``.

    Each task gets one colour: its paths as thin translucent lines, its goal as a star; the start (the
    origin) is a black square. Only ``ax`` is drawn on (no figure or backend is created or changed).

    Args:
        ax: a matplotlib ``Axes``.
        goals: ``[N, 2]`` goals (tensor or nested lists).
        trajectories: ``[N, n, H+1, 2]`` positions of each task's first n episodes, the start included
            (tensor or nested lists; paths of different lengths are fine).
        title: the axes' title.
    """
    goals = torch.as_tensor(goals, dtype=torch.float32).detach().cpu().reshape(-1, 2)
    if len(trajectories) != len(goals):
        raise ValueError(
            f"plot_trajectories got {len(goals)} goals but trajectories for {len(trajectories)} tasks; "
            f"pass trajectories of shape [N, n, H+1, 2] with N = len(goals)."
        )
    for i, (goal, paths) in enumerate(zip(goals, trajectories)):
        c = COLORS[i % len(COLORS)]
        for path in paths:
            xy = torch.as_tensor(path, dtype=torch.float32).detach().cpu().reshape(-1, 2)
            ax.plot(xy[:, 0].tolist(), xy[:, 1].tolist(), "-", color=c, lw=0.8, alpha=0.5)
        gx, gy = goal.tolist()
        ax.plot([gx], [gy], marker="*", ls="none", color=c, ms=14, mec="k", label=f"task {i} ({gx:.2f}, {gy:.2f})")
    ax.plot([0.0], [0.0], marker="s", ls="none", color="k", ms=7, label="start")
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(title)
