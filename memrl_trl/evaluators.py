"""Evaluators: how well a meta-policy w adapts to a set of evaluation tasks, exactly or by sampling.

This module holds the classes that score an adaptation (the trainer calls them at every evaluation);
:mod:`memrl_trl.evaluate` is the command, ``python -m memrl_trl.evaluate RUN_DIR``, that measures a saved run's
adaptation curves with them.

An evaluator adapts w to every evaluation task with the algorithm's own adaptation (for MEMRL the inner solver
of Algorithm 1, step 6), R times independently (``repeats``: one adaptation draw misreads a task's return by up
to 0.07 on the grid), and scores the iterates θ^0 = w, θ^1, ..., θ^K of each draw:

* :class:`ExactEvaluator` (``evaluator=exact``, tabular families only): exact J_i(θ^k) by dynamic programming
  and the optimal J*_i by value iteration (the env's ``exact_model``), so ``normalized_*`` returns J_i / J*_i;
* :class:`SampledEvaluator` (``evaluator=sampled``, any family): the discounted Σ_h γ^h r_h and undiscounted
  Σ_h r_h returns of ``episodes`` fresh episodes per task, with Student-t 95% confidence intervals (over the R
  draws, or over the episodes when R = 1). Nothing is called "normalized": no optimum is known. Families whose
  batches carry ``("next", "success")`` (Meta-World) also get the success rate of w and of θ̃ (an episode
  succeeds if any of its steps does).

Both are called as ``evaluator(algo, sampler, tasks, iteration)`` and return one JSON-ready entry (per-task
lists, ``mean`` over tasks, per-draw values under ``draws``, and the ``curve`` of returns against the inner step
k). Draw 0 runs on the run's random stream, as evaluation always has, so a run's training is the same whatever
R is; draws 1..R-1 run on streams forked from (seed, iteration, draw) and leave the run's stream untouched.
The curves record the iterates θ^0 = w, θ^1, ..., θ^K through the ``on_iterate`` hook of the algorithm's
``adapt`` (:func:`adaptation_iterates`), so the sampler or exact oracle is used as it is.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from memrl_trl.envs.family import (
    FIGURE_TASKS,
    KeepsFigureTrajectories,
    SupportsExactModel,
    flat_task_fields,
    random_generators,
)
from memrl_trl.objectives.policy_gradient import sampled_return, valid_mask
from memrl_trl.stats import mean_ci95, t975
from memrl_trl.streams import draw_seed, isolated_stream

__all__ = ["ExactEvaluator", "SampledEvaluator", "adaptation_iterates", "curve_points", "episode_returns",
           "episode_successes"]


def episode_returns(batch: TensorDictBase, gamma: float, discounted: bool = True) -> torch.Tensor:
    """Return of every episode of a ``[*T, D, H]`` batch, ``[*T, D]``: Σ_h γ^h r_h (or Σ_h r_h) over the steps
    up to and including the first done (the rest belong to episodes that a collector started after it)."""
    bs = batch.batch_size
    reward = batch.get(("next", "reward")).reshape(bs)
    done = batch.get(("next", "done"), None)
    if done is not None:
        reward = reward * valid_mask(done.reshape(bs))
    if discounted:
        reward = reward * gamma ** torch.arange(bs[-1], dtype=reward.dtype, device=reward.device)
    return reward.sum(-1)


def episode_successes(batch: TensorDictBase) -> torch.Tensor | None:
    """Whether each episode of a ``[*T, D, H]`` batch succeeded, ``[*T, D]`` (1.0 or 0.0): ``("next", "success")``
    > 0 at any step up to and including its first done (later steps belong to the next episode); ``None`` for a
    batch without a success key."""
    success = batch.get(("next", "success"), None)
    if success is None:
        return None
    bs = batch.batch_size
    hit = success.reshape(bs) > 0
    done = batch.get(("next", "done"), None)
    if done is not None:
        hit = hit & valid_mask(done.reshape(bs))
    return hit.any(-1).to(torch.float32)


def adaptation_iterates(algo, sampler, steps: int | None):
    """(θ^0, ..., θ^K', the adaptation result) of one adaptation of ``algo`` from its w on ``sampler``'s tasks.

    The iterates come from the ``on_iterate`` hook of ``algo.adapt`` (copies of every θ^k at which the
    adaptation evaluated its objective), then θ̃ itself; a solve that stopped early (the ν rule) gives fewer.
    """
    seen: list[TensorDictBase] = []
    result = algo.adapt(sampler, steps=steps, on_iterate=seen.append)
    K = algo.inner.steps if steps is None else int(steps)
    points = seen[:K] + [result.theta]
    return points, result


def curve_points(points: list[TensorDictBase], K: int) -> list[TensorDictBase]:
    """θ^k for k = 0..K; a solve that stopped early (the ν rule) stays at its last iterate."""
    return (points + [points[-1]] * (K + 1 - len(points)))[: K + 1]


def _batches(env, episodes: int | None) -> int:
    """Whole batches of the env's D trajectories that hold ``episodes`` episodes per task (one for ``None``)."""
    if episodes is None:
        return 1
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"evaluator.episodes must be an integer >= 1; got {episodes!r}.")
    return math.ceil(int(episodes) / env.batch_size[1])


def _mean(rows: list[list[float]]) -> list[float]:
    """Elementwise mean of equal-length lists (over draws)."""
    return [sum(col) / len(col) for col in zip(*rows)]


class _Evaluator:
    """What both evaluators share: R adaptation draws, the run's stream for draw 0, forked streams after it."""

    name = "base"
    headline = ""
    per_task_keys: tuple[str, ...] = ()
    per_task_logs: tuple[str, ...] = ()

    def __init__(self, env, policy, gamma: float, repeats: int = 3, seed: int = 0, curve: bool = True,
                 adapted_step: int | None = None):
        if adapted_step is not None and (int(adapted_step) != adapted_step or adapted_step < 1):
            raise ValueError(f"evaluator.adapted_step must be null (the algorithm's K) or an integer >= 1; got "
                             f"{adapted_step!r}.")
        self.adapted_step = None if adapted_step is None else int(adapted_step)
        if int(repeats) != repeats or repeats < 1:
            raise ValueError(f"evaluator.repeats (adaptation draws per evaluation) must be an integer >= 1; "
                             f"got {repeats!r}.")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1]; got {gamma!r}.")
        self.env, self.policy, self.gamma = env, policy, float(gamma)
        self.repeats, self.seed, self.curve = int(repeats), int(seed), bool(curve)

    def _adapted_k(self, K: int) -> int:
        """The inner step whose iterate the ``adapted`` scores are of: K, or ``adapted_step`` when it is smaller."""
        return K if self.adapted_step is None else min(self.adapted_step, K)

    def __call__(self, algo, sampler, tasks: TensorDictBase, iteration: int = 0, steps: int | None = None,
                 repeats: int | None = None) -> dict:
        """Adapt ``algo``'s w to ``tasks`` R times and score it (one JSON-ready entry).

        Args:
            algo: a :class:`~memrl_trl.meta.MetaAlgorithm`.
            sampler: the sampler (or exact oracle) of an env with ``len(tasks)`` tasks.
            tasks: task parameters ``[N]``.
            iteration: the meta-iteration (recorded, and part of the extra draws' seeds).
            steps: inner steps of the adaptation (default: the algorithm's K).
            repeats: R for this call (default: the evaluator's).
        """
        R = self.repeats if repeats is None else int(repeats)
        K = algo.inner.steps if steps is None else int(steps)
        sampler.set_tasks(tasks)
        draws = []
        for r in range(R):
            if r == 0:
                draws.append(self._draw(algo, sampler, tasks, K, first=True))
                continue
            with isolated_stream(draw_seed(self.seed, iteration, r), random_generators(self.env)):
                draws.append(self._draw(algo, sampler, tasks, K, first=False))
        entry = {**flat_task_fields(tasks), **self._combine(draws, K)}
        entry["iteration"] = int(iteration)
        return entry

    def _draw(self, algo, sampler, tasks, K: int, first: bool) -> dict:
        raise NotImplementedError

    def _combine(self, draws: list[dict], K: int) -> dict:
        raise NotImplementedError


class ExactEvaluator(_Evaluator):
    """Exact returns J_i (dynamic programming) of w and of each adaptation draw, for tabular families.

    Args:
        env: the evaluation env; its ``exact_model(gamma)`` gives the tabular model (the grid's
            :class:`~memrl_trl.exact.TabularGrid`), which takes the task TensorDicts as they are (any fields; the
            model reads its own), so the evaluator never names a family's task fields.
        policy: the policy whose parameters are swapped in.
        gamma: discount γ.
        repeats: R, independent adaptation draws per evaluation (their mean is reported).
        seed: the run's seed (for the extra draws' streams).
        curve: also score every inner iterate θ^k (cheap here: one DP per k).
        episodes: fresh episodes of θ̃_i behind ``sampled_adapted_return`` (rounded up to whole batches of D);
            ``None``: one batch.
        adapted_step: ``None``: θ̃_i is θ^K, the algorithm's own K; k ≥ 1: θ̃_i is θ^k (``min(k, K)``).

    Per task: ``optimal_return`` J*_i, ``meta_return`` J_i(w), ``adapted_return`` J_i(θ̃_i) (mean over draws),
    their ``normalized_*`` ratios, ``sampled_adapted_return`` (mean over D fresh trajectories of θ̃_i, over
    draws), ``inner_steps``, ``paths`` (greedy path of draw 0's adapted policy) and the ``curve`` of
    ``normalized_return`` against k.
    """

    name = "exact"
    headline = "normalized_adapted_return"
    per_task_logs = ("normalized_adapted_return", "normalized_meta_return")
    per_task_keys = ("optimal_return", "meta_return", "adapted_return", "normalized_adapted_return",
                     "normalized_meta_return", "sampled_adapted_return", "inner_steps")

    def __init__(self, env, policy, gamma: float, repeats: int = 3, seed: int = 0, curve: bool = True,
                 episodes: int | None = None, adapted_step: int | None = None):
        super().__init__(env, policy, gamma, repeats, seed, curve, adapted_step)
        self.batches = _batches(env, episodes)
        if not isinstance(env, SupportsExactModel):
            raise ValueError(f"evaluator=exact needs a tabular task family (an env with exact_model(gamma)); "
                             f"{type(env).__name__} has none. Use evaluator=sampled.")
        self.tabular = env.exact_model(self.gamma)

    def _returns(self, params: TensorDictBase, tasks: TensorDictBase) -> torch.Tensor:
        with torch.no_grad():
            return self.tabular.expected_return(self.tabular.policy_probs(self.policy, params), tasks)

    def __call__(self, algo, sampler, tasks, iteration: int = 0, steps: int | None = None,
                 repeats: int | None = None) -> dict:
        with torch.no_grad():
            self._j_star = self.tabular.optimal_return(tasks)
            self._j_meta = self._returns(algo.w.data, tasks)
        return super().__call__(algo, sampler, tasks, iteration, steps, repeats)

    def _draw(self, algo, sampler, tasks, K: int, first: bool) -> dict:
        # The order of random draws is that of the evaluation before evaluators existed (the adaptation, then
        # one batch of θ̃), so draw 0 reproduces those numbers exactly.
        points, result = adaptation_iterates(algo, sampler, K)
        k = self._adapted_k(K)
        theta = result.theta if k == K else curve_points(points, K)[k]
        with torch.no_grad():
            probs = self.tabular.policy_probs(self.policy, theta)
            out = {"adapted_return": self.tabular.expected_return(probs, tasks),
                   "sampled_adapted_return": torch.stack([sampled_return(sampler.sample(theta), self.gamma)
                                                          for _ in range(self.batches)]).mean(0),
                   "inner_steps": result.steps.clamp_max(k).float()}
            if self.curve:
                out["curve"] = torch.stack([self._returns(p, tasks) for p in curve_points(points, K)])
            if first:
                out["paths"] = [self.tabular.greedy_path(p).int().tolist() for p in probs]
        return out

    def _combine(self, draws: list[dict], K: int) -> dict:
        j_star, j_meta = self._j_star, self._j_meta
        stack = {key: torch.stack([d[key] for d in draws]) for key in ("adapted_return", "sampled_adapted_return",
                                                                        "inner_steps")}
        adapted = stack["adapted_return"].mean(0)
        normalized = adapted / j_star
        out = {
            "optimal_return": j_star.tolist(),
            "meta_return": j_meta.tolist(),
            "adapted_return": adapted.tolist(),
            "normalized_meta_return": (j_meta / j_star).tolist(),
            "normalized_adapted_return": normalized.tolist(),
            "sampled_adapted_return": stack["sampled_adapted_return"].mean(0).tolist(),
            "inner_steps": [int(x) if x == int(x) else x for x in stack["inner_steps"].mean(0).tolist()],
            "paths": draws[0]["paths"],
            "repeats": len(draws),
            "draws": {
                "normalized_adapted_return": (stack["adapted_return"] / j_star).tolist(),
                "sampled_adapted_return": stack["sampled_adapted_return"].tolist(),
            },
        }
        if self.curve:
            curve = torch.stack([d["curve"] for d in draws]).mean(0) / j_star       # [K + 1, N]
            out["curve"] = {"k": list(range(K + 1)), "normalized_return": curve.tolist()}
        per_draw_mean = (stack["adapted_return"] / j_star).mean(-1).tolist()
        _, lo, hi = mean_ci95(per_draw_mean)
        out["mean"] = {
            "normalized_adapted_return": sum(out["normalized_adapted_return"]) / len(adapted),
            "normalized_adapted_return_ci95": [lo, hi],
            "normalized_meta_return": sum(out["normalized_meta_return"]) / len(adapted),
            "sampled_adapted_return": sum(out["sampled_adapted_return"]) / len(adapted),
        }
        return out


class SampledEvaluator(_Evaluator):
    """Sampled returns of w and of each adaptation draw, for any task family.

    Args:
        env: the evaluation env (``[N tasks, D]``; the adaptation samples D trajectories per inner step, as in
            training).
        policy: the policy whose parameters are swapped in.
        gamma: discount γ of the discounted return.
        repeats: R, independent adaptation draws per evaluation.
        episodes: fresh episodes per task and scored point (rounded up to whole batches of D).
        seed: the run's seed (for the extra draws' streams).
        curve: score every inner iterate θ^k (``episodes`` more episodes per k); ``False`` scores only k = 0
            (w) and k = K (θ̃).
        adapted_step: ``None``: the ``adapted`` scores are those of θ̃ = θ^K, the algorithm's own K; k ≥ 1: those
            of θ^k (the first k inner steps, ``min(k, K)``), e.g. 1 for the peers' one-step protocol whatever the
            algorithm's K. The ``curve`` keeps every k either way.

    Per task: ``sampled_meta_return`` and ``sampled_adapted_return`` (discounted), ``sampled_undiscounted_*``,
    each with its ``*_ci95`` [low, high], ``inner_steps``, and the ``curve`` of both returns against k. When the
    env's batches carry ``("next", "success")``, also the success rates ``sampled_meta_success`` and
    ``sampled_adapted_success`` (share of episodes that succeed, :func:`episode_successes`), with their CIs and
    curve (``sampled_success``).
    """

    name = "sampled"
    headline = "sampled_adapted_return"
    per_task_logs = ("sampled_adapted_return", "sampled_meta_return")
    per_task_keys = ("sampled_meta_return", "sampled_adapted_return", "sampled_undiscounted_meta_return",
                     "sampled_undiscounted_adapted_return", "sampled_meta_success", "sampled_adapted_success",
                     "inner_steps")
    _METRICS = (("sampled_return", True), ("sampled_undiscounted_return", False))
    #: each score's entry key, for w ("meta") and θ̃ ("adapted"); success only when the batches carry it
    _KEYS = {"sampled_return": "sampled_{}_return", "sampled_undiscounted_return": "sampled_undiscounted_{}_return",
             "sampled_success": "sampled_{}_success"}

    def __init__(self, env, policy, gamma: float, repeats: int = 3, episodes: int | None = None, seed: int = 0,
                 curve: bool = True, adapted_step: int | None = None):
        super().__init__(env, policy, gamma, repeats, seed, curve, adapted_step)
        self.batches = _batches(env, episodes)
        self.keep = int(env.figure_trajectories or 0) if isinstance(env, KeepsFigureTrajectories) else 0

    def _score(self, sampler, params: TensorDictBase) -> tuple[dict, TensorDictBase]:
        """Per-episode returns ``[N, episodes]`` of each metric at ``params``, and the first batch."""
        batches = [sampler.sample(params) for _ in range(self.batches)]
        scores = {name: torch.cat([episode_returns(b, self.gamma, disc) for b in batches], dim=-1)
                  for name, disc in self._METRICS}
        successes = [episode_successes(b) for b in batches]
        if successes[0] is not None:
            scores["sampled_success"] = torch.cat(successes, dim=-1)
        return scores, batches[0]

    def _draw(self, algo, sampler, tasks, K: int, first: bool) -> dict:
        points, result = adaptation_iterates(algo, sampler, K)
        ks = list(range(K + 1)) if self.curve else sorted({0, self._adapted_k(K), K})
        full = curve_points(points, K)
        scored = {}
        with torch.no_grad():
            for k in ks:
                scores, batch = self._score(sampler, full[k])
                scored[k] = scores
        out = {"scores": scored, "inner_steps": result.steps.tolist(), "ks": ks}
        if first and self.keep:
            out["trajectories"] = _positions(batch[:FIGURE_TASKS], self.keep)
        return out

    def _combine(self, draws: list[dict], K: int) -> dict:
        ks = draws[0]["ks"]
        R = len(draws)
        n = len(draws[0]["inner_steps"])
        out: dict = {"repeats": R, "episodes": int(draws[0]["scores"][0]["sampled_return"].shape[-1])}
        means: dict = {}
        for name in [metric for metric in self._KEYS if metric in draws[0]["scores"][0]]:
            per_draw = {k: torch.stack([d["scores"][k][name] for d in draws]) for k in ks}   # [R, N, episodes]
            for which, k in (("meta", 0), ("adapted", self._adapted_k(K))):
                key = self._KEYS[name].format(which)
                x = per_draw[k]
                out[key] = x.mean((0, 2)).tolist()
                out[key + "_ci95"] = [_ci(x[:, i]) for i in range(n)]
                means[key] = float(x.mean())
                means[key + "_ci95"] = list(mean_ci95(x.mean((1, 2)).tolist())[1:]) if R > 1 else _pooled_ci(x[0])
                out.setdefault("draws", {})[key] = x.mean(2).tolist()
            out.setdefault("curve", {"k": ks})[name] = [per_draw[k].mean((0, 2)).tolist() for k in ks]
        out["inner_steps"] = _mean([d["inner_steps"] for d in draws])
        if "trajectories" in draws[0]:
            out["trajectories"] = draws[0]["trajectories"]
        out["mean"] = means
        return out


def _ci(x: torch.Tensor) -> list[float]:
    """95% CI of one task's mean return from ``[R, episodes]``: over the R draw means when R ≥ 2 (the adaptation
    is random too), otherwise over the episodes of the single draw."""
    values = x.mean(-1).tolist() if x.shape[0] > 1 else x.reshape(-1).tolist()
    _, lo, hi = mean_ci95(values)
    return [lo, hi]


def _pooled_ci(x: torch.Tensor) -> list[float]:
    """95% CI of the mean over tasks of per-task means, from one draw ``[N, episodes]`` (tasks independent)."""
    n, e = x.shape
    m = float(x.mean())
    if e < 2:
        return [m, m]
    var = float((x.var(-1, unbiased=True) / e).sum()) / n**2
    half = t975(n * (e - 1)) * math.sqrt(var)
    return [m - half, m + half]


def _positions(batch: TensorDictBase, n: int) -> list:
    """The positions of the first ``n`` episodes of each task of ``batch`` ``[N][n][H+1][obs]``, each held at its
    last valid state after its first done. A family that keeps its state under ``"position"`` (the point) is drawn
    from it: ``"observation"`` is what the policy saw, which env transforms (``ObservationNorm``) may rescale."""
    key = "position" if "position" in batch.keys() else "observation"
    obs = batch.get(key)
    nxt = batch.get(("next", key))
    bs = batch.batch_size
    path = torch.cat([obs[:, :n, :1], nxt[:, :n]], dim=2)              # [N, n, H+1, obs]
    done = batch.get(("next", "done")).reshape(bs)[:, :n]
    valid = torch.cat([torch.ones_like(done[..., :1]), valid_mask(done)], dim=-1)
    idx = (valid.long().cumsum(-1) - 1).clamp_min(0)                  # last valid index so far
    last = valid.long().sum(-1, keepdim=True) - 1
    idx = torch.minimum(idx, last)
    path = path.gather(2, idx.unsqueeze(-1).expand_as(path))
    return path.tolist()
