"""MuJoCo meta-RL task families (HalfCheetah-Vel, HalfCheetah-Dir, Ant-Dir) as one batched TorchRL env each.

One env runs the ``[num_tasks, num_trajectories]`` sub-envs of a meta-batch in a single process: a gymnasium
``SyncVectorEnv`` of B·D MuJoCo envs, autoreset disabled, built once. Every step passes all B·D actions in one call
(to MuJoCo's C ``mujoco.rollout`` for the HalfCheetahs, which advances every sub-env's physics state without a
Python loop; to the vector env's ``step`` otherwise) and returns one TensorDict, so the policy is evaluated once per
step for all sub-envs, each task row with its own adapted parameters (the task-batched policies of
:mod:`memrl_trl.modules`). Changing tasks
(``set_task``) rebuilds nothing: each sub-env's gymnasium env gets its task through its ``set_task`` at the next
reset (:mod:`memrl_trl.envs.gym_locomotion`).

Choices, and how they differ from the peers (MAML, ProMP, pytorch-maml-rl):

* Simulator, observation, reset noise and termination are gymnasium's v5 envs (HalfCheetah-v5: 17-d observation;
  the peers' is 20-d with the torso's centre of mass; Ant-v5: 105-d with contact forces).
* Actions: the policy acts in ``[-action_scale, action_scale]`` and the simulator receives
  ``clip(a / action_scale, -1, 1)``; the peers' scale is 10, so the Gaussian policy's initial std 1 is 0.1 in the
  simulator's units. The stored ``"action"`` is the policy's unclipped sample (its log-probability is exact).
  The control cost is on what the simulator received.
* Observations are not normalised (as the peers); they are float32 copies of gymnasium's float64.
* Randomness: every reset seeds each reset sub-env from the env's own generator ``env.rng``, so the checkpointed
  ``torch.Generator`` holds all of the env's randomness and a resumed run continues bit-identically; inside a
  task-streams block (the trainer's training batches, :mod:`memrl_trl.streams`) task i's sub-envs take their
  seeds from task slot i's stream instead.
* Episodes last at most ``horizon`` steps (100 by default, as the peers); Ant-Dir's healthy termination ends
  some earlier, and the estimator masks the steps after it.
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Mapping

import gymnasium
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from memrl_trl import streams as task_streams
from memrl_trl.envs.family import validate_tasks

__all__ = ["ANT_DIR_ID", "CHEETAH_DIR_ID", "CHEETAH_VEL_ID", "AntDirEnv", "HalfCheetahDirEnv", "HalfCheetahVelEnv",
           "MujocoTaskEnv"]

log = logging.getLogger(__name__)

CHEETAH_VEL_ID = "memrl_trl/HalfCheetahVel-v0"
CHEETAH_DIR_ID = "memrl_trl/HalfCheetahDir-v0"
ANT_DIR_ID = "memrl_trl/AntDir-v0"


def quiet_mujoco() -> None:
    """Send MuJoCo's warnings to this module's logger (debug level) instead of stderr and ``MUJOCO_LOG.TXT``.

    MuJoCo writes every warning (e.g. deprecated model attributes at construction) to a log file in the working
    directory unless a user handler is installed; it is per process, so every env constructor calls it.
    """
    import mujoco

    mujoco.set_mju_user_warning(lambda msg: log.debug("MuJoCo: %s", msg))


def _int_at_least_one(value, name: str) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < 1:
        raise ValueError(f"env.{name} must be an integer >= 1; got {value!r}.")
    return int(value)


class MujocoTaskEnv(EnvBase):
    """B tasks × D trajectories of a gymnasium task env, stepped together as one ``[B, D]`` TorchRL env.

    Subclasses name the gymnasium id (``gym_id``, an env with ``set_task(**fields)``) and the task fields
    (``task_fields``: field -> (low, high), each a scalar per task stored with shape ``[1]``).

    Args:
        num_tasks: tasks B (first batch dim); the trainer fills it in.
        num_trajectories: trajectories D per task (second batch dim).
        horizon: episode length H (truncation); 100 as the peers.
        action_scale: the policy's actions are divided by it before the simulator's clip to its box (the peers: 10).
        tasks: initial task parameters ``[B]`` (a TensorDict or mapping of fields); default: each field's
            ``default_task`` value.
        device: torch device of the tensordicts (the simulation runs on the CPU).
        seed: seed of ``self.rng``, which seeds every sub-env reset.
        simulator: how steps are simulated. ``"gymnasium"``: the vector env's ``step`` (each sub-env's own Python
            ``step``). ``"rollout"``: all B·D sub-envs advance in one call of MuJoCo's C ``rollout`` from their
            physics states, and the observation and reward are computed from the new states on arrays (families
            that define :meth:`_state_outputs`: the HalfCheetahs; the same physics without gymnasium's Python
            ``step`` per sub-env: tested, and timed by ``benchmarks/cheetah_sampling.py``). ``"auto"`` (default):
            ``"rollout"``
            where the family supports it. Resets always go through gymnasium (its reset noise and task setting).
            With ``"rollout"`` and no termination (the HalfCheetahs) the env also offers the direct sampler's
            hooks (``transition``, set per instance, and :meth:`advance_reset_rng`): ``sampler_backend=direct``
            then draws the Collector's batches, bit for bit, without its per-step TensorDicts.
        **env_kwargs: passed to the gymnasium env (e.g. ``ctrl_cost_weight``, ``reset_noise_scale``).

    Keys: ``"observation"`` (float32), ``("task", <field>)`` (float32 ``[..., 1]``), ``"elapsed_steps"`` (int64
    ``[..., 1]``); ``"action"``; ``("next", "reward")`` ``[..., 1]``; ``"done"``, ``"terminated"``, ``"truncated"``.
    """

    gym_id: str = ""
    task_fields: dict[str, tuple[float, float]] = {}
    default_task: dict[str, float] = {}
    #: info entries copied into the tensordicts as float32 ``[..., 1]`` (e.g. Meta-World's ``"success"``)
    info_keys: tuple[str, ...] = ()
    #: whether episodes can end before the horizon (Ant's healthy termination)
    terminates: bool = False

    def __init__(self, num_tasks: int = 1, num_trajectories: int = 10, horizon: int = 100, action_scale: float = 10.0,
                 tasks: TensorDictBase | Mapping | None = None, device: str | torch.device = "cpu",
                 seed: int | None = None, simulator: str = "auto", **env_kwargs):
        B = _int_at_least_one(num_tasks, "num_tasks")
        D = _int_at_least_one(num_trajectories, "num_trajectories")
        self.horizon = _int_at_least_one(horizon, "horizon")
        if not isinstance(action_scale, numbers.Real) or not math.isfinite(action_scale) or not action_scale > 0:
            raise ValueError(f"env.action_scale must be a finite number > 0 (the peers use 10); got {action_scale!r}.")
        fast = type(self)._state_outputs is not MujocoTaskEnv._state_outputs
        if simulator not in ("auto", "gymnasium", "rollout"):
            raise ValueError(f"env.simulator must be auto, gymnasium or rollout; got {simulator!r}.")
        if simulator == "rollout" and not fast:
            raise ValueError(f"env.simulator=rollout is not available for {type(self).__name__} (its observation or "
                             "reward needs more than the physics state); use env.simulator=gymnasium or auto.")
        super().__init__(device=device, batch_size=torch.Size([B, D]))
        self.action_scale = float(action_scale)
        self.env_kwargs = dict(env_kwargs)
        quiet_mujoco()              # the gymnasium ids are registered by `import memrl_trl` (GYM_IDS)
        self._vec = gymnasium.vector.SyncVectorEnv([self._make_sub_env] * (B * D),
                                                   autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED)
        self._sims = [e.unwrapped for e in self._vec.envs]
        space = self._vec.single_action_space
        self._low, self._high = space.low.astype(np.float64), space.high.astype(np.float64)
        self._obs_dim = int(np.prod(self._vec.single_observation_space.shape))
        self.simulator = "rollout" if simulator == "rollout" or (simulator == "auto" and fast) else "gymnasium"
        if self.simulator == "rollout":
            import mujoco

            sim = self._sims[0]
            self._model, self._frame_skip, self._dt = sim.model, sim.frame_skip, sim.dt
            self._physics_layout = mujoco.mjtState.mjSTATE_FULLPHYSICS
            self._physics = np.zeros((B * D, mujoco.mj_stateSize(sim.model, self._physics_layout)))
            self._rollout_data = [mujoco.MjData(sim.model)]
        if self._offers_transition():
            # An instance attribute, set only where the step exists: isinstance(env, SupportsDirectStepping)
            # (memrl_trl.envs.family) checks that `transition` is there, so its presence has to be the answer; a
            # property that raised would be found by Python 3.12's inspect.getattr_static all the same.
            self.transition = self._rollout_transition
        self._make_specs()
        self._tasks = TensorDict({f: torch.full((B, 1), float(self.default_task.get(f, lo)))
                                  for f, (lo, _) in self.task_fields.items()}, batch_size=[B])
        self._steps = torch.zeros(B, D, 1, dtype=torch.int64)
        # the task each sub-env was last reset with, [B·D] per field: what its reward uses until its next reset
        self._sub_env_tasks = {f: np.repeat(v.reshape(B).double().numpy(), D) for f, v in self._tasks.items()}
        if tasks is not None:
            self.set_task(tasks)
        self.set_seed(seed)

    def _make_sub_env(self) -> gymnasium.Env:
        """One of the B·D sub-envs (called B·D times at construction). A hook: families whose gymnasium envs are
        not registered ids (Meta-World) build their own."""
        return gymnasium.make(self.gym_id, disable_env_checker=True, max_episode_steps=self.horizon,
                              **self.env_kwargs)

    def _set_sub_env_task(self, index: int, task: dict[str, float]) -> None:
        """Give sub-env ``index`` (flat, task row ``index // D``) its task before its reset; ``task`` maps each
        field to that row's value. A hook: families whose envs take tasks in another form override it."""
        self._sims[index].set_task(**task)

    def _make_specs(self) -> None:
        bs, dev = self.batch_size, self.device
        scalar = (*bs, 1)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*bs, self._obs_dim), dtype=torch.float32, device=dev),
            task=Composite({f: Bounded(lo, hi, shape=scalar, dtype=torch.float32, device=dev)
                            for f, (lo, hi) in self.task_fields.items()}, shape=bs, device=dev),
            elapsed_steps=Bounded(0, self.horizon, shape=scalar, dtype=torch.int64, device=dev),
            **{k: Unbounded(shape=scalar, dtype=torch.float32, device=dev) for k in self.info_keys},
            shape=bs, device=dev,
        )
        low = torch.as_tensor(self._low * self.action_scale, dtype=torch.float32).expand(*bs, -1)
        high = torch.as_tensor(self._high * self.action_scale, dtype=torch.float32).expand(*bs, -1)
        self.action_spec = Bounded(low.clone(), high.clone(), shape=low.shape, dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=scalar, dtype=torch.float32, device=dev)
        flag = Categorical(2, shape=scalar, dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=bs, device=dev)

    # ---- task API --------------------------------------------------------------------------------
    @property
    def num_tasks(self) -> int:
        return self.batch_size[0]

    def set_task(self, tasks: TensorDictBase | Mapping) -> None:
        """Set each task's parameters (a TensorDict or mapping ``[num_tasks]`` of the fields ``task_fields``,
        each ``[num_tasks]`` or ``[num_tasks, 1]``); they take effect at each sub-env's next reset."""
        if not isinstance(tasks, TensorDictBase):
            if not isinstance(tasks, Mapping):
                raise TypeError(f"set_task takes a TensorDict or mapping of the fields {sorted(self.task_fields)}; "
                                f"got {type(tasks).__name__}.")
            tasks = TensorDict({k: torch.as_tensor(v, dtype=torch.float32) for k, v in tasks.items()},
                               batch_size=[len(next(iter(tasks.values())))] if tasks else [])
        if tasks.batch_size != torch.Size([self.num_tasks]):
            raise ValueError(f"set_task got tasks of batch size {list(tasks.batch_size)} for an env of "
                             f"{self.num_tasks} tasks; pass one value per task (or build the env with num_tasks="
                             f"{tasks.batch_size[0] if tasks.batch_dims else 1}).")
        tasks = TensorDict({k: v.to(torch.float32).reshape(self.num_tasks, 1).cpu() for k, v in tasks.items()},
                           batch_size=[self.num_tasks])
        validate_tasks(tasks, self, name="set_task")
        self._tasks = tasks

    def get_task(self) -> TensorDictBase:
        """The current task parameters: a TensorDict ``[num_tasks]`` of ``[num_tasks, 1]`` fields (a copy)."""
        return self._tasks.clone().to(self.device)

    # ---- EnvBase hooks ---------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator()
        if seed is not None:
            self.rng.manual_seed(seed)

    def _task_td(self) -> TensorDictBase:
        bs = self.batch_size
        return TensorDict({k: v.unsqueeze(1).expand(*bs, 1).clone() for k, v in self._tasks.items()},
                          batch_size=bs).to(self.device)

    def _reset_seeds(self, mask: np.ndarray) -> list[int]:
        """One seed per sub-env ``[B·D]`` for a reset of the sub-envs in ``mask``: drawn for all of them whatever
        the mask, so the env's generator does not depend on which sub-envs terminated; from task i's own stream
        inside a task-streams block, which only the tasks with a sub-env to reset advance."""
        B, D = self.batch_size
        streams = task_streams.current()
        if streams is None:
            return torch.randint(2**31 - 1, (B * D,), generator=self.rng).tolist()
        rows = torch.from_numpy(mask).view(B, D).any(1)
        return streams.integers(0, 2**31 - 1, (D,), rows=rows).reshape(B * D).tolist()

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        B, D = self.batch_size
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(B * D).cpu().numpy()
        if mask is None or mask.all():
            mask = np.ones(B * D, dtype=bool)
        # each reset sub-env gets its task first (gymnasium's reset then draws its noise)
        seeds = self._reset_seeds(mask)
        for k, v in self._tasks.items():
            self._sub_env_tasks[k][mask] = np.repeat(v.reshape(B).double().numpy(), D)[mask]
        for i in np.flatnonzero(mask):
            self._set_sub_env_task(i, {k: float(v[i]) for k, v in self._sub_env_tasks.items()})
        obs, info = self._vec.reset(seed=seeds, options={"reset_mask": mask})
        if self.simulator == "rollout":
            import mujoco

            for i in np.flatnonzero(mask):
                mujoco.mj_getState(self._model, self._sims[i].data, self._physics[i], self._physics_layout)
        self._steps[torch.from_numpy(mask).view(B, D)] = 0
        out = TensorDict(
            observation=torch.from_numpy(obs).to(torch.float32).view(B, D, self._obs_dim),
            task=self._task_td(),
            elapsed_steps=self._steps.clone(),
            batch_size=self.batch_size,
        )
        for k in self.info_keys:
            out[k] = torch.zeros(B, D, 1)
        return out.to(self.device)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # _step returns the reward as [*batch, 1] and all three done keys: EnvBase's post-processing is a no-op
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def _simulator_action(self, action: torch.Tensor) -> np.ndarray:
        """The policy's actions ``[B, D, A]`` as the simulator receives them: clip(a / action_scale) ``[B·D, A]``."""
        B, D = self.batch_size
        action = action.detach().to("cpu", torch.float64).reshape(B * D, -1).numpy()
        return np.clip(action / self.action_scale, self._low, self._high)

    def _offers_transition(self) -> bool:
        """Whether this env has the direct sampler's step: ``simulator="rollout"`` and no termination or info
        keys (the HalfCheetahs)."""
        return self.simulator == "rollout" and not self.info_keys and not self.terminates

    def _rollout_transition(self, observation: torch.Tensor, action: torch.Tensor, **task) -> tuple:
        """The direct sampler's step (``sampler_backend=direct``), offered as ``env.transition`` where
        :meth:`_offers_transition`: ``transition(observation, action, **task) -> (next_observation, reward, None)``,
        where the observation and the task are those of the sub-envs' own state (set at their last reset) and only
        the action is read."""
        B, D = self.batch_size
        obs, reward, _, _ = self._rollout_step(self._simulator_action(action))
        return (torch.from_numpy(obs).to(torch.float32).view(B, D, self._obs_dim).to(self.device),
                torch.from_numpy(reward).to(torch.float32).view(B, D, 1).to(self.device), None)

    def advance_reset_rng(self) -> None:
        """Consume the reset seeds' randomness exactly as a reset of every sub-env does, without resetting them.

        The direct sampler calls it where a Collector resets the env (when it is built and after the last step of a
        batch, a reset that the next batch's own reset makes moot), so both backends draw the same seeds."""
        B, D = self.batch_size
        self._reset_seeds(np.ones(B * D, dtype=bool))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B, D = self.batch_size
        action = self._simulator_action(tensordict.get("action"))
        if self.simulator == "rollout":
            obs, reward, terminated, info = self._rollout_step(action)
        else:
            obs, reward, terminated, _, info = self._vec.step(action)
        elapsed_steps = tensordict.get("elapsed_steps").cpu() + 1
        self._steps = elapsed_steps.clone()
        terminated = torch.from_numpy(terminated).view(B, D, 1)
        truncated = elapsed_steps >= self.horizon
        out = TensorDict(
            observation=torch.from_numpy(obs).to(torch.float32).view(B, D, self._obs_dim),
            task=tensordict.get("task").clone(),
            elapsed_steps=elapsed_steps,
            reward=torch.from_numpy(reward).to(torch.float32).view(B, D, 1),
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
            batch_size=self.batch_size,
        )
        for k in self.info_keys:
            out[k] = torch.as_tensor(info[k], dtype=torch.float32).view(B, D, 1)
        return out.to(self.device)

    def _rollout_step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """One env step of every sub-env in one ``mujoco.rollout`` call: ``frame_skip`` physics steps with the
        control held, as gymnasium's ``do_simulation``, from and into ``self._physics`` (time, qpos, qvel, act)."""
        from mujoco import rollout

        nq = self._model.nq
        before = self._physics
        control = np.repeat(action[:, None, :], self._frame_skip, axis=1)
        states, _ = rollout.rollout(self._model, self._rollout_data, before, control, nstep=self._frame_skip)
        after = np.ascontiguousarray(states[:, -1])
        self._physics = after
        qpos, qvel = after[:, 1:1 + nq], after[:, 1 + nq:1 + nq + self._model.nv]
        x_velocity = (qpos[:, 0] - before[:, 1]) / self._dt
        obs, reward = self._state_outputs(qpos, qvel, x_velocity, action)
        return obs, reward, np.zeros(len(action), dtype=bool), {"x_velocity": x_velocity}

    def _state_outputs(self, qpos: np.ndarray, qvel: np.ndarray, x_velocity: np.ndarray,
                       action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(observation, reward)`` of every sub-env ``[B·D, ...]`` from its physics state after a step, for
        ``simulator="rollout"``; families whose outputs need more than the state (Ant's contact forces) leave it."""
        raise NotImplementedError

    def _row_tasks(self, field: str) -> np.ndarray:
        """Each sub-env's value of a task field ``[B·D]``, as of its last reset (a ``set_task`` in between takes
        effect at the next reset, as in the sub-envs' own gymnasium step)."""
        return self._sub_env_tasks[field]

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._vec.close()
        super().close(raise_if_closed=raise_if_closed)


def _cheetah_obs(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """HalfCheetah-v5's observation: qpos without the x coordinate, then qvel."""
    return np.concatenate([qpos[:, 1:], qvel], axis=1)


class HalfCheetahVelEnv(MujocoTaskEnv):
    """HalfCheetah-Vel (MAML, ProMP, pytorch-maml-rl): run at a target velocity, r = -|v_x - v_goal| - 0.05‖a‖².

    The task field is ``velocity`` (the sampler draws v_goal ~ U[0, 2]; the env accepts [-3, 3]).
    ``HalfCheetahVelEnv(num_tasks=2, num_trajectories=5).rollout(100, break_when_any_done=False)`` is a
    ``[2, 5, 100]`` batch. See :class:`MujocoTaskEnv` for the arguments.
    """

    gym_id = CHEETAH_VEL_ID
    task_fields = {"velocity": (-3.0, 3.0)}
    default_task = {"velocity": 1.0}

    def _state_outputs(self, qpos, qvel, x_velocity, action):
        forward = -np.abs(x_velocity - self._row_tasks("velocity"))
        return _cheetah_obs(qpos, qvel), forward - self._sims[0]._ctrl_cost_weight * np.square(action).sum(-1)


class HalfCheetahDirEnv(MujocoTaskEnv):
    """HalfCheetah-Dir: run forwards (d = +1) or backwards (d = -1), r = d·v_x - 0.05‖a‖² (field ``direction``)."""

    gym_id = CHEETAH_DIR_ID
    task_fields = {"direction": (-1.0, 1.0)}
    default_task = {"direction": 1.0}

    def _state_outputs(self, qpos, qvel, x_velocity, action):
        forward = self._row_tasks("direction") * x_velocity
        return _cheetah_obs(qpos, qvel), forward - self._sims[0]._ctrl_cost_weight * np.square(action).sum(-1)


class AntDirEnv(MujocoTaskEnv):
    """Ant-Dir: gymnasium's Ant-v5 with the forward term d·v_x, healthy termination (field ``direction``)."""

    gym_id = ANT_DIR_ID
    terminates = True
    task_fields = {"direction": (-1.0, 1.0)}
    default_task = {"direction": 1.0}
