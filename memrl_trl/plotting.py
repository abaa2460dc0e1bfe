"""Figures of a run that every family gets: return against the inner step k and over meta-iterations, and the
adaptation curves of ``python -m memrl_trl.evaluate``; plus the helpers the families' own figures share.

A family's own figures (the grid's panels after the paper's Figure 1, point navigation's trajectories) are in its
module of :mod:`memrl_trl.envs.plots`, reached through the env's ``plot_run``
(:class:`~memrl_trl.envs.family.SupportsFigures`), so this module names no family.

Figures are drawn on ``matplotlib.figure.Figure`` objects and written to files, without pyplot, so importing
this module never changes the backend of a notebook or script.
"""

from __future__ import annotations

import matplotlib
from matplotlib.figure import Figure

__all__ = ["COLORS", "new_figure", "plot_adaptation_curves", "plot_inner_step_curves", "plot_learning_curve",
           "save_figure"]

#: the colour cycle of matplotlib's defaults: task or line i gets ``COLORS[i % len(COLORS)]``
COLORS = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]


def new_figure(**kwargs) -> Figure:
    """A ``matplotlib.figure.Figure`` (no pyplot, so no backend is chosen or changed)."""
    return Figure(**kwargs)


def save_figure(fig: Figure, path) -> None:
    """Lay ``fig`` out tightly and write it to ``path`` at 120 dpi, as every figure of a run."""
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
    fig = new_figure(figsize=(6.5, 4.2))
    ax = fig.subplots()
    for i, (label, c) in enumerate(curves.items()):
        color = COLORS[i % len(COLORS)]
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
    save_figure(fig, path)


def _curve_metric(entry: dict) -> str:
    curve = entry["curve"]
    return next(k for k in ("normalized_return", "sampled_undiscounted_return", "sampled_return") if k in curve)


def plot_inner_step_curves(first: dict, last: dict, path) -> None:
    """Return against the inner step k of the adaptation, per evaluation task (thin) and mean (thick), at the
    first and the last evaluation. k = 0 is the meta-policy w, k = K the adapted θ̃ (mean over the draws)."""
    if "curve" not in last:
        return
    metric = _curve_metric(last)
    fig = new_figure(figsize=(6.5, 4.2))
    ax = fig.subplots()
    for entry, color in ((first, COLORS[0]), (last, COLORS[1])):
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
    save_figure(fig, path)


def plot_learning_curve(history: list[dict], headline: str, path) -> None:
    """The evaluation's mean adapted and meta returns over tasks against the meta-iteration t, with the 95% CI
    of the adapted return where the evaluator gives one."""
    meta = headline.replace("adapted", "meta")
    its = [h["iteration"] for h in history]
    fig = new_figure(figsize=(6.5, 4.2))
    ax = fig.subplots()
    ax.plot(its, [h["mean"][headline] for h in history], "-o", ms=3, color=COLORS[0], label="adapted θ̃")
    band = [h["mean"].get(headline + "_ci95") for h in history]
    if all(b is not None for b in band):
        ax.fill_between(its, [b[0] for b in band], [b[1] for b in band], color=COLORS[0], alpha=0.2, lw=0)
    if all(meta in h["mean"] for h in history):
        ax.plot(its, [h["mean"][meta] for h in history], "--", color=COLORS[1], label="meta-policy w")
    ax.set(xlabel="meta-iteration t", ylabel=f"{headline.replace('_', ' ')} (mean over tasks)")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)
