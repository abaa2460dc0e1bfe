"""MAML's 2-D point navigation benchmark as a batched TorchRL environment.

Finn, Abbeel and Levine, "Model-Agnostic Meta-Learning for Fast Adaptation of Deep Networks" (ICML 2017),
Section 5.3, as implemented by pytorch-maml-rl's ``2DNavigation-v0``: a point starts at the origin, each action
is a velocity clipped to ``[-0.1, 0.1]²``, the reward is minus the Euclidean distance of the next position to
the task's goal, and goals are drawn uniformly from ``[-0.5, 0.5]²``. Episodes last H = 100 steps.

One env holds a batch ``[num_tasks, num_trajectories]``: row i runs task i, column j its j-th trajectory. The
goals live in an env buffer (``set_task`` / ``get_task``) and are copied into every tensordict under
``("task", "goal")``, so ``_step`` only reads its input.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["GOAL_HIGH", "GOAL_LOW", "PointNavigationEnv"]

#: The benchmark's task distribution: goals uniform on [GOAL_LOW, GOAL_HIGH]².
GOAL_LOW, GOAL_HIGH = -0.5, 0.5


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _is_int_at_least_one(value) -> bool:
    return _is_number(value) and int(value) == value and value >= 1


class PointNavigationEnv(EnvBase):
    """Batched 2-D point navigation (MAML's benchmark), one goal per task.

    Definition (Finn et al. 2017, Section 5.3; pytorch-maml-rl's ``2DNavigation``): the state is a position
    s ∈ R², s_0 = (0, 0). An action a ∈ R² is a velocity, clipped elementwise to ``[-max_action, max_action]``,
    and s' = s + clip(a). Task i rewards r = -‖s' - g_i‖₂, measured at the next state as pytorch-maml-rl does.
    Episodes are truncated at step H. With ``goal_tolerance=tol`` an episode also terminates when
    |s'_x - g_x| < tol and |s'_y - g_y| < tol (pytorch-maml-rl's rule, with tol = 0.01).

    Differences from pytorch-maml-rl: termination is optional and off by default (``goal_tolerance=None``), so
    every episode lasts exactly H steps; pass ``goal_tolerance=0.01`` for pytorch-maml-rl's early end. Tasks
    are sampled the same way, one goal per task of a meta-batch from U[-0.5, 0.5]² (``sample_tasks``).

    The policy may emit any real action: the env clips it, and the action stored under ``"action"`` is the
    unclipped one, so the log-probabilities computed from a batch are those of what the policy sampled. The
    action spec's box only tells random policies (``rand_action``) and users the effective range.

    With termination on, done sub-envs are reset on their own (partial resets, in ``rollout`` and collectors).
    ``_reset`` therefore returns every key for the full batch, goals included from the env's buffer: TorchRL
    fills the keys a partial reset leaves out with zeros, which would silently move those goals to the origin.

    Args:
        num_tasks: number of tasks B run side by side (first batch dim).
        num_trajectories: trajectories D per task (second batch dim); pytorch-maml-rl uses 20.
        horizon: episode length H (100 in the benchmark); episodes are truncated at step H.
        max_action: half-width of the action box; actions are clipped to ``[-max_action, max_action]²``.
        goal_tolerance: ``None`` (no termination) or the tolerance of the termination rule above.
        goals: initial goals ``[num_tasks, 2]`` (a tensor, nested lists, or a mapping with ``"goal"``);
            defaults to the origin for every task.
        device: torch device.
        seed: seed of ``self.rng``, the generator ``sample_tasks`` draws from when given none.

    Keys: ``"observation"`` (float32 position (x, y), the policy's input), ``"position"`` (the same position: the state
    that ``_step`` reads, so that an observation transform such as ``ObservationNorm`` changes what the policy sees and
    never the dynamics, as TorchRL's ``PendulumEnv`` keeps ``th``/``thdot``), ``("task", "goal")`` (float32 (x, y)),
    ``"elapsed_steps"`` (int64, ``[..., 1]``); action ``"action"`` (float32 ``[..., 2]``); reward ``("next", "reward")``
    ``[..., 1]``; ``"done"``, ``"terminated"``, ``"truncated"`` (bool ``[..., 1]``).

    >>> env = PointNavigationEnv(num_tasks=4, num_trajectories=20, horizon=100, seed=0)
    >>> env.set_task(env.sample_tasks())
    >>> env.rollout(100, break_when_any_done=False).batch_size
    torch.Size([4, 20, 100])
    """

    def __init__(
        self,
        num_tasks: int = 1,
        num_trajectories: int = 20,
        horizon: int = 100,
        max_action: float = 0.1,
        goal_tolerance: float | None = None,
        goals: torch.Tensor | Sequence[Sequence[float]] | Mapping | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ):
        for name, value in (("num_tasks", num_tasks), ("num_trajectories", num_trajectories), ("horizon", horizon)):
            if not _is_int_at_least_one(value):
                raise ValueError(f"env.{name} must be an integer >= 1; got {value!r}.")
        if not _is_number(max_action) or not max_action > 0:
            raise ValueError(
                f"env.max_action must be a finite number > 0 (the benchmark uses 0.1); got {max_action!r}."
            )
        if goal_tolerance is not None and (not _is_number(goal_tolerance) or not float(goal_tolerance) > 0):
            raise ValueError(
                f"env.goal_tolerance must be None (no termination) or a number > 0 "
                f"(pytorch-maml-rl uses 0.01); got {goal_tolerance!r}."
            )
        super().__init__(device=device, batch_size=torch.Size([int(num_tasks), int(num_trajectories)]))
        self.horizon = int(horizon)
        self.max_action = float(max_action)
        self.goal_tolerance = None if goal_tolerance is None else float(goal_tolerance)
        self._make_specs()
        self.register_buffer("goals", torch.zeros(int(num_tasks), 2, device=self.device))
        if goals is not None:
            self.set_task(goals)
        self.set_seed(seed)

    def _make_specs(self) -> None:
        bs, dev = self.batch_size, self.device
        position = Unbounded(shape=(*bs, 2), dtype=torch.float32, device=dev)
        self.observation_spec = Composite(
            observation=position,
            position=position.clone(),
            task=Composite(goal=position.clone(), shape=bs, device=dev),
            elapsed_steps=Bounded(0, self.horizon, shape=(*bs, 1), dtype=torch.int64, device=dev),
            shape=bs, device=dev,
        )
        self.action_spec = Bounded(-self.max_action, self.max_action, shape=(*bs, 2), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(*bs, 1), dtype=torch.float32, device=dev)
        flag = Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=bs, device=dev)

    # ---- task API (learn2learn's verbs) ----------------------------------------------------------
    @property
    def num_tasks(self) -> int:
        return self.batch_size[0]

    def set_task(self, tasks: TensorDictBase | Mapping | torch.Tensor | Sequence[Sequence[float]]) -> None:
        """Set the goal of each task; it takes effect at the next reset.

        Args:
            tasks: a TensorDict or mapping with ``"goal"`` of shape ``[num_tasks, 2]`` (what ``sample_tasks`` and
                ``get_task`` return), or the goals themselves as a tensor / nested lists ``[num_tasks, 2]``.
        """
        if isinstance(tasks, (TensorDictBase, Mapping)):
            if "goal" not in tasks.keys():
                raise ValueError(
                    f"set_task got a task TensorDict/mapping without a 'goal' entry (keys: {list(tasks.keys())}); "
                    f"pass {{'goal': goals}} with goals of shape [num_tasks, 2], e.g. env.sample_tasks()."
                )
            tasks = tasks["goal"]
        goals = torch.as_tensor(tasks, dtype=torch.float32)
        if goals.ndim != 2 or goals.shape[-1] != 2:
            raise ValueError(
                f"set_task expects goals of shape [num_tasks, 2] (one (x, y) position per task); "
                f"got shape {tuple(goals.shape)}. Stack one goal per task along the first dim."
            )
        if goals.shape[0] != self.num_tasks:
            raise ValueError(
                f"set_task got {goals.shape[0]} goals for an env of {self.num_tasks} tasks; "
                f"pass exactly env.num_tasks goals or build the env with num_tasks={goals.shape[0]}."
            )
        if not torch.isfinite(goals).all():
            raise ValueError(f"set_task expects finite goal coordinates; got {goals.tolist()}. Replace NaN/inf goals.")
        self.goals.copy_(goals.to(self.device))

    def get_task(self) -> TensorDictBase:
        """The current tasks: ``TensorDict(goal=[num_tasks, 2], batch_size=[num_tasks])`` (a copy)."""
        return TensorDict(goal=self.goals.clone(), batch_size=[self.num_tasks], device=self.device)

    def sample_tasks(self, num_tasks: int | None = None, generator: torch.Generator | None = None) -> TensorDictBase:
        """Goals drawn from the benchmark's distribution U[-0.5, 0.5]² (apply them with ``set_task``).

        Args:
            num_tasks: how many tasks; defaults to ``env.num_tasks``.
            generator: a CPU ``torch.Generator`` to draw from; defaults to the env's own ``self.rng``.

        Returns:
            ``TensorDict(goal=[num_tasks, 2], batch_size=[num_tasks])`` on the env's device.
        """
        if num_tasks is not None and not _is_int_at_least_one(num_tasks):
            raise ValueError(f"sample_tasks needs num_tasks to be an integer >= 1; got {num_tasks!r}.")
        n = self.num_tasks if num_tasks is None else int(num_tasks)
        gen = self.rng if generator is None else generator
        goals = GOAL_LOW + (GOAL_HIGH - GOAL_LOW) * torch.rand(n, 2, generator=gen)
        return TensorDict(goal=goals.to(self.device), batch_size=[n], device=self.device)

    # ---- EnvBase hooks --------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        # The dynamics and resets are deterministic; the generator only feeds sample_tasks (and is checkpointed).
        self.rng = torch.Generator()
        if seed is not None:
            self.rng.manual_seed(seed)

    #: the keys that hold the state (copies of the untransformed observation), which the direct sampler writes too
    state_keys = ("position",)

    def advance_reset_rng(self) -> None:
        """Consume the env's generator as one reset does: nothing, since every episode starts at the origin.

        The direct sampler calls it where a Collector would reset the env.
        """

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        bs = self.batch_size
        return TensorDict(
            observation=torch.zeros(*bs, 2, device=self.device),
            position=torch.zeros(*bs, 2, device=self.device),
            task=TensorDict(goal=self.goals.unsqueeze(1).expand(*bs, 2).clone(), batch_size=bs, device=self.device),
            elapsed_steps=torch.zeros(*bs, 1, dtype=torch.int64, device=self.device),
            batch_size=bs, device=self.device,
        )

    def transition(self, observation: torch.Tensor, action: torch.Tensor,
                   goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The dynamics, reward and termination on plain tensors.

        Args:
            observation: positions s ``[..., 2]``.
            action: raw (unclipped) actions a ``[..., 2]``.
            goal: goals g ``[..., 2]``.

        Returns:
            ``(s', r, terminated)`` with s' = s + clip(a, -max_action, max_action) ``[..., 2]``,
            r = -‖s' - g‖₂ ``[..., 1]``, and ``terminated`` = (|s' - g| < goal_tolerance in both coordinates)
            as a bool ``[..., 1]``, or ``None`` when ``goal_tolerance`` is None. ``_step`` and the direct sampler
            both use it, so the two agree by construction.
        """
        obs = observation + action.clamp(-self.max_action, self.max_action).to(observation.dtype)
        delta = obs - goal
        reward = -torch.linalg.vector_norm(delta, dim=-1, keepdim=True)
        terminated = None
        if self.goal_tolerance is not None:
            terminated = (delta.abs() < self.goal_tolerance).all(-1, keepdim=True)
        return obs, reward, terminated

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # EnvBase.step post-processes every step: reshape the reward to its spec and add missing done keys.
        # _step already returns the reward as [*batch, 1] and all three done keys, so that is a no-op here
        # (a test checks the two agree); type checks still run when asked for.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        goal = tensordict["task", "goal"]
        # the state is "position", never "observation", which transforms may rewrite (state_keys)
        obs, reward, terminated = self.transition(tensordict["position"], tensordict["action"], goal)
        elapsed_steps = tensordict["elapsed_steps"] + 1
        truncated = elapsed_steps >= self.horizon
        if terminated is None:
            terminated, done = torch.zeros_like(truncated), truncated
        else:
            done = terminated | truncated
        return TensorDict(
            observation=obs.clone(),
            position=obs,
            # the sub-tensordict carries the device too: otherwise the outer constructor converts it
            task=TensorDict(goal=goal, batch_size=tensordict.batch_size, device=self.device),
            elapsed_steps=elapsed_steps,
            reward=reward,
            done=done,
            terminated=terminated,
            truncated=truncated,
            batch_size=tensordict.batch_size, device=self.device,
        )

    # ---- figures (the task-family contract's optional hooks) -------------------------------------
    #: episodes per task the sampled evaluator keeps for :meth:`plot_run`
    figure_trajectories = 3

    def plot_run(self, history: list[dict], figures: Path, max_tasks: int = 8) -> None:
        """``trajectories.png``: the first episodes of each evaluation task's adapted policy with its goal, at the
        first and at the last evaluation (at most ``max_tasks`` tasks, so the paths stay readable).

        A thin hook: the figures are in :mod:`memrl_trl.envs.plots.point`, imported here so that importing the env
        never imports matplotlib; the hook stays on the env because the env is all the trainer knows of a family
        (:class:`~memrl_trl.envs.family.SupportsFigures`)."""
        from memrl_trl.envs.plots.point import plot_run

        plot_run(history, figures, max_tasks)

    def plot_trajectories(self, ax, goals, trajectories, title: str = "") -> None:
        """Draw trajectories of (adapted) policies with their goals on a matplotlib ``Axes``
        (:func:`memrl_trl.envs.plots.point.plot_trajectories`, which documents the arguments)."""
        from memrl_trl.envs.plots.point import plot_trajectories

        plot_trajectories(ax, goals, trajectories, title)
