"""Exact evaluation of a meta-policy on tabular tasks.

For each evaluation goal i: J_i(w) (the meta-policy, before adaptation), J_i(θ̃_i) with θ̃_i from the
algorithm's own adaptation (the configured inner solver, on sampled trajectories), and J*_i by value
iteration. Returns are exact (DP), so the comparison carries no Monte-Carlo noise beyond the adaptation's.
"""

from __future__ import annotations

import torch

from memrl_trl.exact.tabular import TabularGrid
from memrl_trl.objectives.policy_gradient import sampled_return

__all__ = ["evaluate"]


def evaluate(algo, sampler, tabular: TabularGrid, goals: torch.Tensor, gamma: float,
             steps: int | None = None) -> dict:
    """Adapt to ``goals`` with ``algo`` and score w and θ̃ exactly.

    Args:
        algo: a :class:`~memrl_trl.meta.MetaAlgorithm`.
        sampler: a :class:`~memrl_trl.adaptation.TrajectorySampler` whose env has ``len(goals)`` tasks.
        tabular: the tabular model of the env.
        goals: ``[N, 2]`` evaluation goals.
        gamma: discount of the sampled returns.
        steps: inner steps for the adaptation (default: the algorithm's K).

    Returns:
        a JSON-ready dict of per-task lists: ``goal``, ``optimal_return``, ``meta_return``,
        ``adapted_return``, ``normalized_meta_return``, ``normalized_adapted_return``,
        ``sampled_adapted_return`` (mean over D fresh trajectories of θ̃_i), ``inner_steps`` and
        ``paths`` (greedy path of each adapted policy from the start cell).
    """
    sampler.set_tasks(goals)
    result = algo.adapt(sampler, steps=steps)
    with torch.no_grad():
        j_star = tabular.optimal_return(goals)
        j_meta = tabular.expected_return(tabular.policy_probs(algo.policy, algo.w.data), goals)
        probs = tabular.policy_probs(algo.policy, result.theta)
        j_adapted = tabular.expected_return(probs, goals)
        sampled = sampled_return(sampler.sample(result.theta), gamma)
        paths = [tabular.greedy_path(p) for p in probs]
    return {
        "goal": goals.int().tolist(),
        "optimal_return": j_star.tolist(),
        "meta_return": j_meta.tolist(),
        "adapted_return": j_adapted.tolist(),
        "normalized_meta_return": (j_meta / j_star).tolist(),
        "normalized_adapted_return": (j_adapted / j_star).tolist(),
        "sampled_adapted_return": sampled.tolist(),
        "inner_steps": result.steps.tolist(),
        "paths": [p.int().tolist() for p in paths],
    }
