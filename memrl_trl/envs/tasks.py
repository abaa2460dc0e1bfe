"""Task distributions p (Algorithm 1, step 3: sample a batch of tasks i ~ p), with train / held-out splits.

A sampler draws the task parameters of one meta-batch (``sample``) and names the tasks used for evaluation
(``eval_tasks``). Task parameters are a TensorDict ``[n]`` with one entry per field of the env's task spec
(``("task", <field>)`` in its tensordicts), of any shape and dtype. Fields are the samplers' keyword arguments,
so a config reads like the task it describes::

    FixedTaskSampler(goal=[[4, 4], [-4, 3], [2, -4]])                     # a fixed list (the paper's 3 goals)
    BoxTaskSampler(goal={"low": [-0.5, -0.5], "high": [0.5, 0.5]})      # a continuous box (2-D navigation)
    DiscreteTaskSampler(direction=[-1.0, 1.0])                            # a discrete set (run forwards/backwards)

Every sampler has a train / held-out split: a fixed list can name ``held_out`` tasks, a discrete set keeps a
``held_out_fraction`` of its combinations out of training, and a box evaluates on ``num_eval_tasks`` tasks drawn
with ``split_seed`` (distinct from every training draw with probability 1; with ``num_train_tasks`` training
draws from a fixed pool drawn apart from them). All draws take the torch generator of the run, so a run's
randomness lives in one place and is checkpointed with it. ``check(env)`` validates everything a sampler can
produce against the env's task spec before anything runs (:func:`~memrl_trl.envs.family.validate_tasks`).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase

from memrl_trl.envs.family import validate_tasks

__all__ = ["BoxTaskSampler", "DiscreteTaskSampler", "FixedTaskSampler", "TaskSampler", "UniformTaskSampler"]


def _as_tensor(value, name: str) -> torch.Tensor:
    t = value if isinstance(value, torch.Tensor) else torch.as_tensor(_plain(value), dtype=torch.float32)
    if t.ndim == 0:
        raise ValueError(f"{name} must be a list with one value per task; got {value!r}.")
    return t


def _plain(value):
    """OmegaConf containers to plain lists (torch.as_tensor does not read ListConfig)."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, Sequence) and not isinstance(value, str):
        return [_plain(v) for v in value]
    return value


def _check_fraction(value: float, name: str, allow_zero: bool) -> float:
    lo_ok = value >= 0 if allow_zero else value > 0
    if not (lo_ok and value < 1):
        raise ValueError(f"tasks.{name} must be in {'[0' if allow_zero else '(0'}, 1); got {value!r}.")
    return float(value)


class TaskSampler:
    """Base class: training tasks drawn per meta-batch and a fixed set of evaluation tasks.

    Attributes:
        train_tasks: the finite pool of training tasks ``[n]`` (sampled without replacement), or ``None`` for a
            continuous distribution (every draw is new).
    """

    train_tasks: TensorDictBase | None = None

    @property
    def max_meta_batch_size(self) -> int | None:
        """The largest meta-batch a draw without replacement allows (``None``: any)."""
        return None if self.train_tasks is None else len(self.train_tasks)

    def sample(self, num_tasks: int, generator: torch.Generator | None = None) -> TensorDictBase:
        """``num_tasks`` distinct training tasks ``[num_tasks]``, uniformly at random from the pool."""
        n = len(self.train_tasks)
        if not 1 <= num_tasks <= n:
            raise ValueError(
                f"cannot sample {num_tasks} distinct tasks from {n} training tasks; "
                f"set algo.meta_batch_size to a value in [1, {n}]."
            )
        idx = torch.randperm(n, generator=generator)[:num_tasks]
        return self.train_tasks[idx].clone()

    def eval_tasks(self) -> TensorDictBase:
        raise NotImplementedError

    def check(self, env) -> None:
        """Validate every task this sampler can produce against ``env``'s task spec (raises ``ValueError``)."""
        if self.train_tasks is not None:
            validate_tasks(self.train_tasks, env, "tasks")
        validate_tasks(self.eval_tasks(), env, "tasks (evaluation)")


def _fields_td(fields: Mapping, name: str = "tasks") -> TensorDictBase:
    if not fields:
        raise ValueError(f"{name}: give at least one task field, e.g. goal=[[4, 4], [-4, 3]].")
    tensors = {k: _as_tensor(v, f"{name}.{k}") for k, v in fields.items()}
    sizes = {k: len(v) for k, v in tensors.items()}
    if len(set(sizes.values())) != 1:
        raise ValueError(f"{name}: every field needs one value per task; got counts {sizes}.")
    n = next(iter(sizes.values()))
    if n < 1:
        raise ValueError(f"{name}: the task list is empty; give at least one task.")
    return TensorDict(tensors, batch_size=[n])


class FixedTaskSampler(TaskSampler):
    """A fixed list of tasks, used for meta-training and, unless ``held_out`` names others, for evaluation.

    Args:
        held_out: the evaluation tasks, as a mapping field -> values (the same fields); ``None`` evaluates on
            the training tasks (the paper's setting).
        **fields: field -> one value per task, e.g. ``goal=[[4, 4], [-4, 3], [2, -4]]``.
    """

    def __init__(self, held_out: Mapping | None = None, **fields):
        self.train_tasks = _fields_td(fields)
        self.held_out = None if held_out is None else _fields_td(held_out, "tasks.held_out")
        if self.held_out is not None and set(self.held_out.keys()) != set(self.train_tasks.keys()):
            raise ValueError(f"tasks.held_out has fields {sorted(self.held_out.keys())}; the training tasks have "
                             f"{sorted(self.train_tasks.keys())}. Give both the same fields.")

    def eval_tasks(self) -> TensorDictBase:
        return (self.train_tasks if self.held_out is None else self.held_out).clone()


class UniformTaskSampler(TaskSampler):
    """Goals uniform over the cells of the paper's grid, with a reproducible train / held-out split.

    Args:
        size: grid half-width; the cells are ``{-size..size}²``.
        held_out_fraction: share of cells kept out of meta-training and used for evaluation.
        split_seed: seed of the split, independent of the run's seed so that every run sees the same split.
        num_eval_tasks: evaluate on this many held-out goals (the first of a fixed shuffle); ``None`` for all.
    """

    def __init__(self, size: int = 5, held_out_fraction: float = 0.2, split_seed: int = 0,
                 num_eval_tasks: int | None = None):
        if not 0.0 < held_out_fraction < 1.0:
            raise ValueError(f"tasks.held_out_fraction must be in (0, 1); got {held_out_fraction}.")
        r = torch.arange(-size, size + 1, dtype=torch.float32)
        cells = torch.cartesian_prod(r, r)
        perm = torch.randperm(len(cells), generator=torch.Generator().manual_seed(split_seed))
        n_held = max(1, round(held_out_fraction * len(cells)))
        self.held_out_goals = cells[perm[:n_held]]
        self.train_goals = cells[perm[n_held:]]
        if num_eval_tasks is not None and not 1 <= num_eval_tasks <= n_held:
            raise ValueError(f"tasks.num_eval_tasks must be in [1, {n_held}] (the held-out goals); "
                             f"got {num_eval_tasks}.")
        self.num_eval_tasks = num_eval_tasks
        self.train_tasks = TensorDict(goal=self.train_goals, batch_size=[len(self.train_goals)])

    def eval_tasks(self) -> TensorDictBase:
        goals = self.held_out_goals[: self.num_eval_tasks].clone()
        return TensorDict(goal=goals, batch_size=[len(goals)])


class DiscreteTaskSampler(TaskSampler):
    """Every combination of a few discrete values per field, e.g. a direction d ∈ {-1, +1}.

    Args:
        held_out_fraction: share of the combinations kept out of training for evaluation (0: evaluate on the
            training tasks, as with two directions, where nothing can be held out).
        split_seed: seed of the split.
        num_eval_tasks: evaluate on this many of the held-out (or, with no split, training) tasks.
        **fields: field -> the list of its values, e.g. ``direction=[-1.0, 1.0]``.
    """

    def __init__(self, held_out_fraction: float = 0.0, split_seed: int = 0, num_eval_tasks: int | None = None,
                 **fields):
        if not fields:
            raise ValueError("tasks: give at least one field with its values, e.g. direction=[-1.0, 1.0].")
        values = {k: _as_tensor(v, f"tasks.{k}") for k, v in fields.items()}
        for k, v in values.items():
            if len(torch.unique(v.reshape(len(v), -1), dim=0)) != len(v):
                raise ValueError(f"tasks.{k} lists a value twice: {v.tolist()}; give each value once.")
        combos = list(itertools.product(*[range(len(v)) for v in values.values()]))
        all_tasks = TensorDict({k: v[torch.tensor([c[j] for c in combos])] for j, (k, v) in enumerate(values.items())},
                               batch_size=[len(combos)])
        frac = _check_fraction(held_out_fraction, "held_out_fraction", allow_zero=True)
        perm = torch.randperm(len(combos), generator=torch.Generator().manual_seed(split_seed))
        n_held = round(frac * len(combos))
        if frac > 0 and not 1 <= n_held < len(combos):
            raise ValueError(f"tasks.held_out_fraction={frac} holds out {n_held} of {len(combos)} tasks; it must "
                             "leave at least one task on each side. Use 0 to evaluate on the training tasks.")
        self.train_tasks = all_tasks[perm[n_held:]] if n_held else all_tasks
        self._eval = all_tasks[perm[:n_held]] if n_held else all_tasks
        if num_eval_tasks is not None and not 1 <= num_eval_tasks <= len(self._eval):
            raise ValueError(f"tasks.num_eval_tasks must be in [1, {len(self._eval)}]; got {num_eval_tasks}.")
        self.num_eval_tasks = num_eval_tasks

    def eval_tasks(self) -> TensorDictBase:
        return self._eval[: self.num_eval_tasks].clone()


class BoxTaskSampler(TaskSampler):
    """Task parameters uniform in a box, e.g. 2-D navigation's goals g ~ U[-0.5, 0.5]².

    Args:
        num_eval_tasks: number of held-out evaluation tasks, drawn once from ``split_seed``.
        split_seed: seed of the held-out draw (and of the training pool), independent of the run's seed.
        num_train_tasks: ``None`` (default): every meta-batch draws fresh tasks from the box; an integer: a
            fixed pool of that many training tasks (drawn after the held-out ones), sampled without replacement.
        **fields: field -> ``{"low": ..., "high": ...}`` (scalars or lists of one shape), e.g.
            ``goal={"low": [-0.5, -0.5], "high": [0.5, 0.5]}``.
    """

    def __init__(self, num_eval_tasks: int = 20, split_seed: int = 0, num_train_tasks: int | None = None,
                 **fields):
        if not fields:
            raise ValueError("tasks: give at least one field with its box, e.g. goal={low: [-0.5, -0.5], "
                             "high: [0.5, 0.5]}.")
        self.low, self.high = {}, {}
        for k, box in fields.items():
            box = _plain(box)
            if not isinstance(box, Mapping) or set(box) != {"low", "high"}:
                raise ValueError(f"tasks.{k} must be a box {{low: ..., high: ...}}; got {box!r}.")
            low = torch.as_tensor(box["low"], dtype=torch.float32)
            high = torch.as_tensor(box["high"], dtype=torch.float32)
            if low.shape != high.shape:
                raise ValueError(f"tasks.{k}.low and tasks.{k}.high must have one shape; got {list(low.shape)} "
                                 f"and {list(high.shape)}.")
            if not bool(torch.isfinite(low).all() and torch.isfinite(high).all()) or bool((low > high).any()):
                raise ValueError(f"tasks.{k} needs finite bounds with low <= high; got low={low.tolist()}, "
                                 f"high={high.tolist()}.")
            self.low[k], self.high[k] = low, high
        for name, value in (("num_eval_tasks", num_eval_tasks), ("num_train_tasks", num_train_tasks)):
            if value is not None and (int(value) != value or value < 1):
                raise ValueError(f"tasks.{name} must be an integer >= 1; got {value!r}.")
        split = torch.Generator().manual_seed(int(split_seed))
        self._eval = self._draw(int(num_eval_tasks), split)
        self.train_tasks = None if num_train_tasks is None else self._draw(int(num_train_tasks), split)

    def _draw(self, n: int, generator: torch.Generator | None) -> TensorDictBase:
        return TensorDict({k: self.low[k] + (self.high[k] - self.low[k]) * torch.rand((n, *self.low[k].shape),
                                                                                        generator=generator)
                           for k in self.low}, batch_size=[n])

    def sample(self, num_tasks: int, generator: torch.Generator | None = None) -> TensorDictBase:
        if self.train_tasks is not None:
            return super().sample(num_tasks, generator)
        if int(num_tasks) != num_tasks or num_tasks < 1:
            raise ValueError(f"algo.meta_batch_size must be an integer >= 1; got {num_tasks!r}.")
        return self._draw(int(num_tasks), generator)

    def eval_tasks(self) -> TensorDictBase:
        return self._eval.clone()

    def check(self, env) -> None:
        corners = TensorDict({k: torch.stack([self.low[k], self.high[k]]) for k in self.low}, batch_size=[2])
        validate_tasks(corners, env, "tasks (the box's low and high)")
        super().check(env)
