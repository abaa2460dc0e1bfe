"""The task-family contract: what any TorchRL ``EnvBase`` offers so that the trainer can meta-train on it.

A *task family* is an env class whose instances run a batch of tasks side by side, plus a task sampler (see
:mod:`memrl_trl.envs.tasks`) that draws the tasks' parameters. ``docs/task_families.md`` is the user's guide;
this module is the contract in code, and the only place the trainer learns about an env.

**Required** of the env (``conf/env/<name>.yaml`` is a ``_partial_`` node of its class):

* ``__init__(num_tasks, seed, ...)``: the trainer builds one env of ``algo.meta_batch_size`` tasks for training
  and one of all evaluation tasks, each ``[num_tasks, D]`` (``batch_size``: tasks first, then the D
  trajectories of each task).
* ``set_task(tasks)``: ``tasks`` is a TensorDict ``[num_tasks]`` of task parameters (any fields, any shapes and
  dtypes); it raises on invalid parameters and takes effect at the next reset. ``get_task()`` returns them.
* The task parameters appear in every tensordict under ``("task", <field>)`` (so they are data, as in TorchRL's
  ``PendulumEnv``), and ``observation_spec["task"]`` declares them; its bounds (``Bounded`` specs) are the
  allowed range the trainer checks every task against before anything runs.
* ``"observation"`` (the policy's input) and ``"action"`` keys; ``_step`` never reads its state from
  ``"observation"``, which the run's env transforms (``env.transforms``, :mod:`memrl_trl.envs.transforms`) may rewrite:
  it keeps the state under other keys (as TorchRL's ``PendulumEnv`` keeps ``th``/``thdot``) or inside; reward under
  ``("next", "reward")`` with a trailing dim 1; the three done keys. ``horizon``: the maximum episode length H. One
  batch is one episode per sub-env of at most H steps: ``[tasks, trajectories, time]``. Episodes may end early
  (``terminated``); the estimator masks every step after the first done (collectors auto-reset and keep stepping a new
  episode).
* ``_reset`` returns every key for the full batch (TorchRL zero-fills the keys a partial reset leaves out,
  which would silently overwrite task parameters).
* Randomness: the global torch generator and/or the env's own ``torch.Generator`` at ``env.rng``; both are
  checkpointed (and forked for extra evaluation draws), so resume is exact. To be split-invariant (the same
  trajectories for a task whichever process runs it, :mod:`memrl_trl.streams`), a reset draws from
  ``memrl_trl.streams.current()`` when that is not ``None``: ``[num_tasks, ...]`` numbers, row i for task i.

**Optional** capabilities, each a runtime-checkable :class:`typing.Protocol` below, reached only through the env
(the trainer never imports a family) and tested with ``isinstance(env, <Protocol>)``:

* :class:`SupportsDirectStepping`: ``transition(observation, action, **task) -> (next_observation, reward,
  terminated | None)``, ``advance_reset_rng()`` and ``horizon``: the direct sampler's fast path
  (``sampler_backend=direct``) for envs whose state is their observation. Such an env keeps a copy of that
  state under keys of its own, named in an optional ``state_keys`` (the grid and the point: ``("position",)``),
  which ``_step`` reads instead of ``"observation"``, so that an observation transform (``ObservationNorm``)
  changes what the policy sees and never the dynamics; the direct sampler writes those keys too.
* :class:`SupportsExactModel`: ``exact_model(gamma)``, a :class:`TabularModel` with exact J_i, ∇J_i and J*_i
  (``evaluator=exact``, ``exact=true``).
* :class:`SupportsTaskValidation`: ``validate_tasks(tasks)``, family checks beyond the spec's bounds (the grid:
  integer cells; Meta-World: integer task ids).
* :class:`SupportsFigures`: ``plot_run(history, figures_dir)``, the family's own figures of a run;
  :class:`KeepsFigureTrajectories`: ``figure_trajectories``, how many episodes per task the sampled evaluator keeps
  for them (0: none).
* :class:`SupportsRandomGenerator`: ``rng``, the env's own ``torch.Generator`` (checkpointed, forked for extra
  evaluation draws).

A runtime-checkable protocol only checks that the members are *there* (``hasattr``; Python 3.12 on:
``inspect.getattr_static``), never what they do, so an env must offer a member only when it truly has the
capability: an env whose ``transition`` depends on its configuration (the MuJoCo families: only with
``simulator="rollout"`` and no termination) sets it per instance, in ``__init__``, rather than as a property
that raises. ``tests/envs/test_family_protocols.py`` checks each family's answers.

Figures live in a plotting module per family (:mod:`memrl_trl.envs.plots`), imported inside the env's
``plot_run``, so importing an env never imports matplotlib; the generic figures of every run are in
:mod:`memrl_trl.plotting`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, OneHot

__all__ = ["KeepsFigureTrajectories", "SupportsDirectStepping", "SupportsExactModel", "SupportsFigures",
           "SupportsRandomGenerator", "SupportsTaskValidation", "TabularModel", "as_tasks", "env_facts",
           "flat_task_fields", "random_generators", "task_index", "task_spec", "validate_tasks"]


# ---- optional capabilities ---------------------------------------------------------------------------------
@runtime_checkable
class SupportsDirectStepping(Protocol):
    """The direct sampler's hooks (``sampler_backend=direct``, :class:`~memrl_trl.adaptation.TrajectorySampler`)."""

    #: the maximum episode length H
    horizon: int

    def transition(self, observation: torch.Tensor, action: torch.Tensor,
                   **task: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """One step on plain tensors: ``(next_observation, reward [..., 1], terminated [..., 1] or None)``; ``task``
        holds the fields of ``("task", <field>)`` by name. ``_step`` should use it too, so the two agree."""

    def advance_reset_rng(self) -> None:
        """Consume the env's randomness exactly as one reset does, without building its tensordict."""


@runtime_checkable
class TabularModel(Protocol):
    """What ``exact_model(gamma)`` returns (the grid's :class:`~memrl_trl.exact.TabularGrid`). ``tasks`` is a task
    TensorDict ``[*T]`` of the family's fields; the model reads the fields it needs."""

    def policy_probs(self, actor, params: TensorDictBase | None = None) -> torch.Tensor:
        """π(·|s; θ) at every state, ``[S, A]`` or ``[B, S, A]`` for task-stacked ``params``."""

    def expected_return(self, probs: torch.Tensor, tasks: TensorDictBase) -> torch.Tensor:
        """Exact J_i of ``probs`` on each task, ``[*T]``, differentiable in ``probs``."""

    def optimal_return(self, tasks: TensorDictBase) -> torch.Tensor:
        """Optimal J*_i of each task, ``[*T]``."""

    def greedy_path(self, probs: torch.Tensor, start=None) -> torch.Tensor:
        """The states visited by the greedy policy of ``probs`` ``[S, A]``."""

    def oracle(self, policy, sampler=None, num_tasks: int | None = None):
        """The exact objective source (:class:`~memrl_trl.exact.ExactOracle`) of this model (``exact=true``)."""


@runtime_checkable
class SupportsExactModel(Protocol):
    """A tabular family: exact returns by dynamic programming (``evaluator=exact``, ``exact=true``)."""

    def exact_model(self, gamma: float) -> TabularModel:
        """The env's tabular model with discount ``gamma`` (same size, horizon and start distribution)."""


@runtime_checkable
class SupportsTaskValidation(Protocol):
    """Family rules on task parameters beyond the bounds of ``observation_spec["task"]``."""

    def validate_tasks(self, tasks: TensorDictBase) -> None:
        """Raise a ``ValueError`` naming the field (``tasks.<field>``) for invalid task parameters ``[n]``."""


@runtime_checkable
class SupportsFigures(Protocol):
    """The family's own figures of a run (the trainer calls ``plot_run`` after the last evaluation)."""

    def plot_run(self, history: list[dict], figures: Path) -> None:
        """Write the family's figures of a run's evaluation ``history`` (entries of the evaluator) to ``figures``."""


@runtime_checkable
class KeepsFigureTrajectories(Protocol):
    """Figures that draw evaluation episodes: the sampled evaluator keeps this many per task (0: none)."""

    #: episodes per task whose observations the sampled evaluator keeps (under ``"trajectories"``) for the figures,
    #: for the first :data:`FIGURE_TASKS` evaluation tasks
    figure_trajectories: int


#: evaluation tasks whose episodes the figures draw (and the evaluator keeps): more paths on one panel are
#: unreadable, and keeping them for all N tasks made every checkpoint and eval_history.json carry N·n·(H+1) points
FIGURE_TASKS = 8


@runtime_checkable
class SupportsRandomGenerator(Protocol):
    """An env with its own generator, which checkpoints save and evaluation draws fork."""

    rng: torch.Generator


def task_spec(env):
    """The env's ``observation_spec["task"]``, or a clear error naming the contract."""
    spec = env.observation_spec
    if "task" not in spec.keys():
        raise TypeError(
            f"{type(env).__name__} declares no task parameters: a task family keeps them in the tensordict under "
            "('task', <field>) and declares them in observation_spec['task'] (see docs/task_families.md)."
        )
    return spec["task"]


def _bounds(spec) -> tuple[torch.Tensor, torch.Tensor] | None:
    if isinstance(spec, Bounded):
        return spec.space.low, spec.space.high
    return None


def validate_tasks(tasks: TensorDictBase, env, name: str = "tasks") -> TensorDictBase:
    """Check task parameters ``[n]`` against the env's task spec (fields, shapes, bounds) and its own rules.

    Raises a ``ValueError`` that names the field (``tasks.<field>``), the offending values and the allowed range.
    """
    spec = task_spec(env)
    expected = set(spec.keys())
    given = set(tasks.keys())
    if given != expected:
        raise ValueError(f"{name} has fields {sorted(given)} but {type(env).__name__} takes {sorted(expected)}; "
                         f"give the task sampler exactly these fields.")
    if isinstance(env, SupportsTaskValidation):     # the family's own rules first: their messages are the most specific
        env.validate_tasks(tasks)
    bd = env.batch_dims
    for field in sorted(expected):
        leaf = spec[field]
        shape = tuple(leaf.shape[bd:])
        value = tasks.get(field)
        if tuple(value.shape[1:]) != shape:
            raise ValueError(f"{name}.{field} must have shape [num_tasks, {', '.join(map(str, shape))}] "
                             f"for {type(env).__name__}; got {list(value.shape)}.")
        if value.dtype.is_floating_point and not bool(torch.isfinite(value).all()):
            raise ValueError(f"{name}.{field} must be finite; got {value.tolist()}.")
        bounds = _bounds(leaf)
        if bounds is not None:
            low = bounds[0].reshape(-1, *shape)[0].to(value.dtype)
            high = bounds[1].reshape(-1, *shape)[0].to(value.dtype)
            bad = ((value < low) | (value > high)).reshape(len(value), -1).any(-1)
            if bool(bad.any()):
                lo, hi = low.unique().tolist(), high.unique().tolist()
                rng = f"[{lo[0]:g}, {hi[0]:g}]" if len(lo) == len(hi) == 1 else f"[{low.tolist()}, {high.tolist()}]"
                raise ValueError(f"{name}.{field} {value[bad].tolist()} lie outside the allowed range {rng} of "
                                 f"{type(env).__name__}; move them inside it.")
    return tasks


def env_facts(env) -> dict:
    """Sizes a policy needs, read off the env's specs (filled into a policy config's ``???`` keys).

    ``obs_dim`` (flattened observation size), ``obs_scale`` (the largest |bound| of a bounded observation, else
    1: policies divide by it so inputs lie in [-1, 1]), ``num_actions`` (discrete actions) or ``action_dim``,
    ``action_low`` and ``action_high`` (continuous actions; ``None`` when unbounded), and the specs themselves.
    """
    bd = env.batch_dims
    obs = env.observation_spec["observation"]
    action = env.full_action_spec["action"]
    facts: dict = {"obs_dim": int(math.prod(obs.shape[bd:])), "observation_spec": obs, "action_spec": action}
    bounds = _bounds(obs)
    facts["obs_scale"] = 1.0
    if bounds is not None:
        scale = float(torch.maximum(bounds[0].abs(), bounds[1].abs()).max())
        if math.isfinite(scale) and scale > 0:
            facts["obs_scale"] = scale
    if isinstance(action, (Categorical, OneHot)):
        facts["num_actions"] = int(action.space.n)
    else:
        facts["action_dim"] = int(math.prod(action.shape[bd:]))
        bounds = _bounds(action)            # None for an unbounded action spec
        facts["action_low"] = None if bounds is None else bounds[0].reshape(-1, facts["action_dim"])[0].tolist()
        facts["action_high"] = None if bounds is None else bounds[1].reshape(-1, facts["action_dim"])[0].tolist()
    return facts


def flat_task_fields(tasks: TensorDictBase) -> dict[str, list]:
    """Task parameters as JSON-ready lists, one entry per task, keyed by field (nested keys joined by '.')."""
    out = {}
    for key, value in tasks.items(True, True):
        name = key if isinstance(key, str) else ".".join(key)
        v = value.cpu()
        out[name] = (v.int() if v.dtype.is_floating_point and torch.equal(v, v.round()) and v.abs().max() < 2**24
                     else v).tolist() if v.numel() else []
    return out


def task_index(task: TensorDictBase, pool: TensorDictBase) -> int | None:
    """Index of one task (batch ``[]``) in a finite pool ``[n]``, matching every field; ``None`` if absent."""
    match = torch.ones(len(pool), dtype=torch.bool)
    for key, value in task.items(True, True):
        other = pool.get(key)
        match &= (other == value.unsqueeze(0)).reshape(len(pool), -1).all(-1)
    hits = match.nonzero()
    return int(hits[0, 0]) if len(hits) else None


def random_generators(env) -> list[torch.Generator]:
    """The env's own generators (``env.rng``), which checkpoints save and evaluation draws fork."""
    return [env.rng] if isinstance(env, SupportsRandomGenerator) and isinstance(env.rng, torch.Generator) else []


def as_tasks(value, field: str = "goal") -> TensorDictBase:
    """Task parameters as a TensorDict ``[n]``: a TensorDict or mapping as is, a bare tensor as ``{field: value}``."""
    if isinstance(value, TensorDictBase):
        return value
    if isinstance(value, dict):
        tensors = {k: torch.as_tensor(v) for k, v in value.items()}
        n = len(next(iter(tensors.values())))
        return TensorDict(tensors, batch_size=[n])
    tensor = torch.as_tensor(value)
    return TensorDict({field: tensor}, batch_size=tensor.shape[:1])
