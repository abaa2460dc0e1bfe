"""The paper's 2-D navigation task as a batched TorchRL environment.

Section IV of Toghani, Perez-Salazar and Uribe (arXiv 2305.12216): states are the cells of the grid
{-size..size}², five actions move the agent by (0,0), (0,1), (0,-1), (1,0), (-1,0) (pause, up, down, right,
left; x is the first coordinate), and task i rewards r_i(s, a) = exp(-‖s' - s*_i‖₁) where s' is the next state
and s*_i the task's goal.

One env holds a batch ``[num_tasks, num_trajectories]``: row i runs task i, column j its j-th trajectory.
The goal of each task is a task parameter. It lives in an env buffer (``set_task`` / ``get_task``) and is
copied into every tensordict under ``("task", "goal")``, so ``_step`` only reads its input. ``_reset`` always
returns every key for the full batch: TorchRL merges a partial reset's output into the batch as
``where(~_reset, reset_out, pad=0)``, so a key it omits is zero-filled, which would silently move goals to the
origin.

Episodes have a fixed horizon H and end by truncation only, so all sub-envs finish together and no partial
reset ever happens in a collector.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from memrl_trl import streams as task_streams
from memrl_trl.envs.family import as_tasks
from memrl_trl.envs.grid_actions import ACTION_NAMES, ACTIONS

__all__ = ["ACTIONS", "ACTION_NAMES", "GridNavigationEnv", "check_goals"]



def check_goals(goals: torch.Tensor, size: int, name: str = "goals") -> torch.Tensor:
    """Validate a ``[n, 2]`` tensor of integer goal cells inside ``{-size..size}²`` and return it as float32."""
    goals = torch.as_tensor(goals, dtype=torch.float32)
    if goals.ndim != 2 or goals.shape[-1] != 2:
        raise ValueError(f"{name} must have shape [num_tasks, 2] (one (x, y) cell per task); got {tuple(goals.shape)}.")
    if not torch.equal(goals, goals.round()):
        raise ValueError(f"{name} must be integer grid cells; got {goals.tolist()}.")
    outside = (goals.abs() > size).any(-1)
    if outside.any():
        bad = goals[outside].tolist()
        raise ValueError(
            f"{name} {bad} lie outside the grid: each coordinate must be in [-{size}, {size}] "
            f"(env.size={size}). Move the goal inside the grid or enlarge env.size."
        )
    return goals


class GridNavigationEnv(EnvBase):
    """Batched goal-reaching grid of the paper, one goal per task.

    Args:
        num_tasks: number of tasks B run side by side (first batch dim).
        num_trajectories: trajectories D per task (second batch dim); the paper uses D=10.
        size: half-width of the grid; cells are ``{-size..size}²`` (the paper's 11×11 grid is ``size=5``).
        horizon: episode length H; episodes end by truncation at step H.
        start: ``"uniform"`` for a start cell drawn uniformly over the grid, or an ``(x, y)`` cell.
        goals: initial goals ``[num_tasks, 2]``; defaults to the origin for every task.
        device: torch device.
        seed: seed of the env's own generator (used by the uniform start distribution).
        check_actions: check at every step that actions are integer indices in 0..4 (one reduction and, on
            a GPU, one host sync per step); samplers whose actions are valid by construction may turn it off.

    Keys: ``"observation"`` (float32 (x, y), the policy's input), ``"position"`` (the same cell: the state that
    ``_step`` reads, so that an observation transform such as ``ObservationNorm`` changes what the policy sees and never
    the dynamics, as TorchRL's ``PendulumEnv`` keeps ``th``/``thdot``), ``("task", "goal")``, ``"elapsed_steps"`` (int64
    ``[..., 1]``, the steps taken in the episode: 0 at reset, H at truncation); action ``"action"`` (int64 index 0..4);
    reward ``("next", "reward")`` of shape ``[..., 1]``. No key is one that TorchRL's standard transforms write
    (``StepCounter``'s ``"step_count"``, ``RewardSum``'s ``"episode_reward"``, ``InitTracker``'s ``"is_init"``), so
    wrapping the env in them adds their keys beside its own.

    >>> env = GridNavigationEnv(num_tasks=3, num_trajectories=10, horizon=20)
    >>> env.set_task(TensorDict(goal=torch.tensor([[4, 4], [-4, 3], [2, -4]]), batch_size=[3]))
    >>> env.rollout(20, break_when_any_done=False).batch_size
    torch.Size([3, 10, 20])
    """

    def __init__(
        self,
        num_tasks: int = 1,
        num_trajectories: int = 10,
        size: int = 5,
        horizon: int = 20,
        start: str | Sequence[int] = (0, 0),
        goals: torch.Tensor | Sequence[Sequence[int]] | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        check_actions: bool = True,
    ):
        for name, value in (("num_tasks", num_tasks), ("num_trajectories", num_trajectories),
                            ("size", size), ("horizon", horizon)):
            if int(value) != value or value < 1:
                raise ValueError(f"env.{name} must be an integer >= 1; got {value!r}.")
        super().__init__(device=device, batch_size=torch.Size([int(num_tasks), int(num_trajectories)]))
        self.size, self.horizon = int(size), int(horizon)
        self.check_actions = bool(check_actions)
        if isinstance(start, str):
            if start != "uniform":
                raise ValueError(f"env.start must be 'uniform' or an (x, y) cell; got {start!r}.")
            self.start: str | tuple[int, int] = "uniform"
        else:
            cell = check_goals(torch.as_tensor([list(start)]), self.size, name="env.start")
            self.start = (int(cell[0, 0]), int(cell[0, 1]))
        self._make_specs()
        self.register_buffer("moves", ACTIONS.to(self.device))
        self.register_buffer("goals", torch.zeros(int(num_tasks), 2, device=self.device))
        start_cell = (0, 0) if self.start == "uniform" else self.start
        self.register_buffer("start_cell", torch.tensor(start_cell, dtype=torch.float32, device=self.device))
        if goals is not None:
            self.set_task(goals)
        self.set_seed(seed)

    def _make_specs(self) -> None:
        bs, s, dev = self.batch_size, float(self.size), self.device
        cell = Bounded(low=-s, high=s, shape=(*bs, 2), dtype=torch.float32, device=dev)
        self.observation_spec = Composite(
            observation=cell,
            position=cell.clone(),
            task=Composite(goal=cell.clone(), shape=bs, device=dev),
            elapsed_steps=Bounded(0, self.horizon, shape=(*bs, 1), dtype=torch.int64, device=dev),
            shape=bs, device=dev,
        )
        self.action_spec = Categorical(len(ACTIONS), shape=bs, device=dev)
        self.reward_spec = Unbounded(shape=(*bs, 1), device=dev)
        flag = Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=bs, device=dev)

    # ---- task API (learn2learn's verbs; the task-family contract, memrl_trl.envs.family) -----------
    @property
    def num_tasks(self) -> int:
        return self.batch_size[0]

    def set_task(self, tasks: TensorDictBase | torch.Tensor | Sequence[Sequence[int]]) -> None:
        """Set the goal of each task: a TensorDict ``{"goal": [num_tasks, 2]}`` of integer cells (or the goals
        themselves as a tensor or nested list); takes effect at the next reset."""
        goals = check_goals(as_tasks(tasks)["goal"], self.size)
        if goals.shape[0] != self.num_tasks:
            raise ValueError(
                f"set_task got {goals.shape[0]} goals for an env of {self.num_tasks} tasks; "
                f"pass exactly env.num_tasks goals or build the env with num_tasks={goals.shape[0]}."
            )
        self.goals.copy_(goals.to(self.device))

    def get_task(self) -> TensorDictBase:
        """The current task parameters: ``{"goal": [num_tasks, 2]}``."""
        return TensorDict(goal=self.goals.clone(), batch_size=[self.num_tasks])

    def sample_tasks(self, num_tasks: int | None = None, generator: torch.Generator | None = None) -> TensorDictBase:
        """Goals drawn uniformly over the grid (with ``generator``, or the env's own), to pass to ``set_task``."""
        n = self.num_tasks if num_tasks is None else num_tasks
        goals = torch.randint(-self.size, self.size + 1, (n, 2), generator=generator or self.rng).float()
        return TensorDict(goal=goals, batch_size=[n])

    def validate_tasks(self, tasks: TensorDictBase) -> None:
        """The grid's rule beyond its spec's bounds: goals are integer cells of the grid."""
        check_goals(tasks["goal"], self.size, name="tasks.goal")

    def exact_model(self, gamma: float):
        """The tabular model of this env (exact J_i, ∇J_i, J*_i; ``evaluator=exact`` and ``exact=true``)."""
        from memrl_trl.exact.tabular import TabularGrid

        return TabularGrid.from_env(self, gamma=gamma)

    #: episodes per task the sampled evaluator keeps for :meth:`plot_run`: none, its panels need the exact paths
    figure_trajectories = 0

    def plot_run(self, history: list[dict], figures: Path) -> None:
        """The paper's Figure 1 panels: greedy adapted paths at the first and last evaluation, and per-task
        reward curves (``navigation.png``, ``reward_curves.png``; needs the exact evaluator's paths).

        A thin hook: the figures are in :mod:`memrl_trl.envs.plots.grid`, imported here so that importing the env
        never imports matplotlib. The hook stays on the env because the env is all the trainer knows of a family
        (:class:`~memrl_trl.envs.family.SupportsFigures`) and it holds what the figures need besides the history
        (the grid's ``size``)."""
        from memrl_trl.envs.plots.grid import plot_run

        plot_run(history, figures, self.size)

    # ---- EnvBase hooks --------------------------------------------------------------------------
    #: the keys that hold the state (copies of the untransformed observation), which the direct sampler writes too
    state_keys = ("position",)

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator()
        if seed is not None:
            self.rng.manual_seed(seed)

    def _draw_starts(self) -> torch.Tensor:
        """Start cells ``[*batch, 2]`` (the only randomness of a reset): from the active task streams, task i's from
        its own (:mod:`memrl_trl.streams`), or else from the env's CPU generator."""
        streams = task_streams.current()
        if streams is None:
            return torch.randint(-self.size, self.size + 1, (*self.batch_size, 2), generator=self.rng)
        streams.check_shape(self.batch_size, "a start cell")
        return streams.integers(-self.size, self.size + 1, (*self.batch_size[1:], 2))

    def advance_reset_rng(self) -> None:
        """Consume the env's generator exactly as one reset does, without building its tensordict.

        The direct sampler calls it where a Collector would reset the env (at construction and after the last
        step of a batch), so both backends see the same start cells from the same seed.
        """
        if self.start == "uniform":
            self._draw_starts()

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        bs = self.batch_size
        if self.start == "uniform":
            obs = self._draw_starts().float().to(self.device)
        else:
            obs = self.start_cell.expand(*bs, 2).clone()
        return TensorDict(
            observation=obs.clone(),
            position=obs,
            task=TensorDict(goal=self.goals.unsqueeze(1).expand(*bs, 2).clone(), batch_size=bs, device=self.device),
            elapsed_steps=torch.zeros(*bs, 1, dtype=torch.int64, device=self.device),
            batch_size=bs, device=self.device,
        )

    def transition(self, observation: torch.Tensor, action: torch.Tensor,
                   goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The dynamics and reward on plain tensors: ``(s', r)`` for cells ``s`` ``[..., 2]`` and actions ``[...]``.

        s' = clip(s + move(a), -size, size) (a move off the grid keeps the agent on the border) and
        r = exp(-‖s' - s*‖₁) (Section IV). ``_step`` and the direct sampler both use it, so the two agree
        by construction. Actions are not checked here (``_step`` does). The grid never terminates: the third
        value (``terminated``) is ``None``.
        """
        obs = (observation + self.moves[action]).clamp_(-self.size, self.size)
        reward = torch.exp(-(obs - goal).abs().sum(-1, keepdim=True))
        return obs, reward, None

    def _check_actions(self, action: torch.Tensor) -> None:
        if action.dtype.is_floating_point or action.dtype == torch.bool:
            raise TypeError(
                f"GridNavigationEnv expects integer action indices 0..{len(ACTIONS) - 1} under 'action'; "
                f"got dtype {action.dtype}. Use a Categorical (not OneHot) action distribution."
            )
        lo, hi = torch.aminmax(action)          # one reduction and one host sync for both bounds
        if lo < 0 or hi >= len(ACTIONS):
            bad = action[(action < 0) | (action >= len(ACTIONS))].unique().tolist()
            raise ValueError(
                f"action indices must be in 0..{len(ACTIONS) - 1} "
                f"(pause, up, down, right, left); got {bad}."
            )

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # EnvBase.step post-processes every step: reshape the reward to its spec and add missing done keys.
        # _step already returns the reward as [*batch, 1] and all three done keys, so that is a no-op here, paid
        # at every step (a test checks the two agree); type checks still run when asked for.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"]
        if self.check_actions:
            self._check_actions(action)
        goal = tensordict["task", "goal"]
        # the state is "position", never "observation", which transforms may rewrite (state_keys)
        obs, reward, _ = self.transition(tensordict["position"], action, goal)
        elapsed_steps = tensordict["elapsed_steps"] + 1
        truncated = elapsed_steps >= self.horizon
        return TensorDict(
            observation=obs.clone(),
            position=obs,
            # the sub-tensordict carries the device too: otherwise the outer constructor converts it at every step
            task=TensorDict(goal=goal, batch_size=tensordict.batch_size, device=self.device),
            elapsed_steps=elapsed_steps,
            reward=reward,
            done=truncated,
            terminated=torch.zeros_like(truncated),
            truncated=truncated,
            batch_size=tensordict.batch_size, device=self.device,
        )
