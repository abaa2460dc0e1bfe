"""Meta-World ML1 (Yu et al. 2019) as a task family: one manipulation skill, 50 train and 50 test goal positions.

``metaworld.ML1(env_name, seed=benchmark_seed)`` fixes the benchmark: 50 training and 50 test tasks of one
Sawyer-arm skill (``reach-v3``, ``pick-place-v3``, ...), each task an object and goal position. This family names
them by one integer-valued task field, ``task_id`` ∈ [0, 100): ids 0-49 are the benchmark's train tasks, 50-99
its test tasks. :class:`MetaWorldML1Env` steps ``[num_tasks, D]`` Meta-World envs in one process, as the MuJoCo
locomotion families do (:class:`~memrl_trl.envs.locomotion.MujocoTaskEnv`); :class:`MetaWorldTaskSampler`
meta-trains on the train tasks and evaluates on (the first ``num_eval_tasks``) test tasks.

Meta-World is an optional dependency that pins its own MuJoCo (3.1.1 needs mujoco < 4; the project pins 3.3.0):
``pip install "memrl-trl[metaworld]"`` (from a clone: ``pip install -e ".[metaworld]"``, or ``make install``).
Importing this module does not import Meta-World; building the env does.

What the family is, and how it differs from Meta-World's own vector envs (``gym.make_vec("Meta-World/ML1-...")``):

* Observations are Meta-World's 39-d ones with the goal hidden (ML1's partial observability: entries 36-38 are
  0), so the policy must infer the goal from rewards, which is what adaptation is for. Rewards are Meta-World's
  v2 shaped rewards, in [0, 10] per step.
* ``("next", "success")`` (float32 ``[..., 1]``, 0 or 1) is Meta-World's ``info["success"]`` of every step; an
  episode succeeds if any of its steps does (Meta-World's evaluation ends the episode at the first success),
  which the sampled evaluator reports as ``sampled_{meta,adapted}_success``.
* Episodes last ``horizon`` steps (100 by default; Meta-World's own is its ``max_path_length`` 500, the most this
  env accepts) and never terminate early: success does not end an episode here.
* Actions: Meta-World's are in [-1, 1]⁴ (a Cartesian hand displacement of at most 1 cm per step and a gripper
  effort); ``action_scale`` 1 (the default) passes the policy's actions on clipped to that box.
* Randomness: Meta-World's resets are deterministic given the task (the task fixes the object and goal positions,
  and Meta-World ignores reset seeds), so a batch's randomness is the policy's, drawn from torch's generator.
  The env still draws its per-reset seeds from ``env.rng`` as its parent class does.
* Speed: a Meta-World reset costs about 25 steps (it settles the arm with 100 simulator calls). The sampler's
  Collector resets every sub-env twice per batch (after the last step, and again at the next batch), so a
  sub-env reset again with the same task and no step since keeps its state (:class:`_SkipRepeatedReset`): the
  result is the same (the reset is a function of the task) with half the resets.
"""

from __future__ import annotations

import functools
import logging
import numbers
from collections.abc import Mapping

import gymnasium
import torch
from tensordict import TensorDict, TensorDictBase

from memrl_trl.envs.locomotion import MujocoTaskEnv
from memrl_trl.envs.tasks import TaskSampler

__all__ = ["INSTALL_HINT", "MetaWorldML1Env", "MetaWorldTaskSampler", "import_metaworld", "ml1_benchmark"]

log = logging.getLogger(__name__)

#: how to install the optional dependency (named in every error about it)
INSTALL_HINT = ('pip install "memrl-trl[metaworld]" (from a clone of the repository: pip install -e ".[metaworld]", '
                "or make install)")

#: tasks per side of an ML1 benchmark (Meta-World's ``_N_GOALS``)
ML1_TASKS_PER_SPLIT = 50


class _SkipRepeatedReset(gymnasium.Wrapper):
    """Answers a reset with the last reset's observation when the task has not changed and no step was taken since.

    Exact because a Meta-World reset is a deterministic function of the task (tested), and ignores its seed.
    """

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self._task = None
        self._fresh = None              # (obs, info) of the last reset, while no step followed it

    def set_task(self, task) -> None:
        if task is not self._task:
            self._fresh = None
            self._task = task
            self.env.unwrapped.set_task(task)

    def reset(self, *, seed=None, options=None):
        if self._fresh is None:
            obs, info = self.env.reset(seed=seed, options=options)
            self._fresh = obs.copy(), dict(info)
            return obs, info
        obs, info = self._fresh
        return obs.copy(), dict(info)

    def step(self, action):
        self._fresh = None
        return self.env.step(action)


def import_metaworld():
    """The ``metaworld`` package, or an ``ImportError`` that says how to install it (or the MuJoCo it needs)."""
    import mujoco

    if int(mujoco.__version__.split(".")[0]) >= 4:
        raise ImportError(f"Meta-World 3.1.1 fails to build its envs on mujoco {mujoco.__version__}; install the "
                          "MuJoCo the project pins: pip install mujoco==3.3.0.")
    try:
        import metaworld
    except ImportError as err:
        raise ImportError(f"env=metaworld_ml1 needs the optional Meta-World package, which is not installed: "
                          f"{INSTALL_HINT}. ({err})") from err
    return metaworld


@functools.lru_cache(maxsize=8)
def ml1_benchmark(env_name: str, seed: int = 0):
    """``metaworld.ML1(env_name, seed=seed)``, built once per process (it builds an env and resets it 100 times,
    about 2 s; its tasks and classes are immutable, so every env of a run can share it)."""
    metaworld = import_metaworld()
    if env_name not in metaworld.ML1.ENV_NAMES:
        names = sorted(metaworld.ML1.ENV_NAMES)
        raise ValueError(f"env.env_name={env_name!r} is not a Meta-World v3 env; choose one of {names}.")
    if not isinstance(seed, numbers.Integral) or isinstance(seed, bool):
        raise ValueError(f"env.benchmark_seed must be an integer (it fixes the benchmark's 100 tasks); got {seed!r}.")
    return metaworld.ML1(env_name, seed=int(seed))


class MetaWorldML1Env(MujocoTaskEnv):
    """B tasks × D trajectories of one Meta-World ML1 skill, stepped together as one ``[B, D]`` TorchRL env.

    Args:
        env_name: the Meta-World v3 env, e.g. ``"reach-v3"``, ``"pick-place-v3"``.
        num_tasks: tasks B (first batch dim); the trainer fills it in.
        num_trajectories: trajectories D per task.
        horizon: episode length H, at most Meta-World's ``max_path_length`` (500).
        action_scale: the simulator receives ``clip(a / action_scale, -1, 1)`` (1: Meta-World's own units).
        tasks: initial tasks, ``{"task_id": [B]}`` (default: task 0 everywhere).
        device: torch device of the tensordicts (the simulation runs on the CPU).
        seed: seed of ``self.rng`` (the parent class's per-reset seeds; Meta-World's resets ignore them).
        benchmark_seed: the seed of ``metaworld.ML1``, which fixes its 100 tasks (keep it across runs to compare).
        **env_kwargs: passed to the Meta-World env class (e.g. ``reward_function_version="v1"``).

    Keys: those of :class:`~memrl_trl.envs.locomotion.MujocoTaskEnv`, with the task field ``("task", "task_id")``
    (float32 ``[..., 1]``, integer-valued) and ``"success"`` (float32 ``[..., 1]``). Sub-env ``b·D + d`` runs task
    ``task_id[b]``: ``self.benchmark_tasks[int(task_id[b])]``, a ``metaworld.Task``.
    """

    task_fields = {"task_id": (0.0, 2.0 * ML1_TASKS_PER_SPLIT - 1)}
    default_task = {"task_id": 0.0}
    info_keys = ("success",)

    def __init__(self, env_name: str = "reach-v3", num_tasks: int = 1, num_trajectories: int = 10,
                 horizon: int = 100, action_scale: float = 1.0, tasks: TensorDictBase | Mapping | None = None,
                 device: str | torch.device = "cpu", seed: int | None = None, benchmark_seed: int = 0,
                 **env_kwargs):
        if not isinstance(env_name, str):
            raise ValueError(f"env.env_name must be a Meta-World v3 env name such as 'reach-v3'; got {env_name!r}.")
        benchmark = ml1_benchmark(env_name, benchmark_seed)
        self.env_name, self.benchmark_seed = env_name, int(benchmark_seed)
        self._env_cls = benchmark.train_classes[env_name]
        #: the benchmark's tasks in task-id order: its train tasks, then its test tasks
        self.benchmark_tasks = list(benchmark.train_tasks) + list(benchmark.test_tasks)
        self.num_train_tasks = len(benchmark.train_tasks)
        self.task_fields = {"task_id": (0.0, float(len(self.benchmark_tasks) - 1))}
        limit = int(self._env_cls.max_path_length)
        if isinstance(horizon, numbers.Integral) and not isinstance(horizon, bool) and horizon > limit:
            raise ValueError(f"env.horizon must be <= {limit} (Meta-World's max_path_length for {env_name}); "
                             f"got {horizon}.")
        super().__init__(num_tasks=num_tasks, num_trajectories=num_trajectories, horizon=horizon,
                         action_scale=action_scale, tasks=tasks, device=device, seed=seed, **env_kwargs)

    def _make_sub_env(self) -> gymnasium.Env:
        env = _SkipRepeatedReset(self._env_cls(**self.env_kwargs))
        # a Meta-World env refuses to reset before its first set_task; every reset here sets one first anyway
        env.set_task(self.benchmark_tasks[0])
        return env

    def _set_sub_env_task(self, index: int, task: dict[str, float]) -> None:
        self._vec.envs[index].set_task(self.benchmark_tasks[int(task["task_id"])])

    def validate_tasks(self, tasks: TensorDictBase) -> None:
        """Task ids must be integers (the spec's bounds check their range)."""
        ids = tasks.get("task_id")
        bad = ids != ids.round()
        if bool(bad.any()):
            raise ValueError(f"tasks.task_id must be integers (0-{self.num_train_tasks - 1}: the benchmark's train "
                             f"tasks, {self.num_train_tasks}-{len(self.benchmark_tasks) - 1}: its test tasks); "
                             f"got {ids[bad].tolist()}.")


class MetaWorldTaskSampler(TaskSampler):
    """ML1's split: meta-train on its 50 train tasks (ids 0-49), evaluate on its 50 test tasks (ids 50-99).

    Needs no Meta-World import: tasks are ids, which the env maps to the benchmark's tasks.

    Args:
        num_eval_tasks: evaluate on the first this many tasks of the evaluation split (``None``: all 50); the
            benchmark's tasks are independent draws, so the first n are a random subset.
        eval_split: ``"test"`` (the held-out tasks, ML1's protocol) or ``"train"`` (the training tasks).
    """

    def __init__(self, num_eval_tasks: int | None = None, eval_split: str = "test"):
        if eval_split not in ("test", "train"):
            raise ValueError(f"tasks.eval_split must be 'test' (ML1's held-out tasks) or 'train'; got {eval_split!r}.")
        n = ML1_TASKS_PER_SPLIT
        if num_eval_tasks is not None and (not isinstance(num_eval_tasks, numbers.Integral)
                                           or not 1 <= num_eval_tasks <= n):
            raise ValueError(f"tasks.num_eval_tasks must be an integer in [1, {n}] (or null for all); "
                             f"got {num_eval_tasks!r}.")
        self.num_eval_tasks = n if num_eval_tasks is None else int(num_eval_tasks)
        self.eval_split = eval_split
        ids = torch.arange(2 * n, dtype=torch.float32).unsqueeze(-1)
        self.train_tasks = TensorDict(task_id=ids[:n], batch_size=[n])
        start = n if eval_split == "test" else 0
        self._eval = TensorDict(task_id=ids[start:start + self.num_eval_tasks], batch_size=[self.num_eval_tasks])

    def eval_tasks(self) -> TensorDictBase:
        return self._eval.clone()
