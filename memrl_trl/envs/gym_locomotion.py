"""The locomotion meta-RL tasks as gymnasium MuJoCo v5 envs with a ``set_task`` method, registered with gymnasium.

The tasks of MAML (Finn et al. 2017, Section 5.3), ProMP and pytorch-maml-rl on gymnasium's current MuJoCo envs
(``HalfCheetah-v5``, ``Ant-v5``): the simulator, observation, reset and termination are gymnasium's; only the
reward's forward term depends on the task:

* ``HalfCheetahVelGymEnv``: r = -|v_x - v_goal| - 0.05‖a‖² (target velocity v_goal, drawn from U[0, 2]).
* ``HalfCheetahDirGymEnv``: r = d·v_x - 0.05‖a‖² (direction d ∈ {-1, +1}).
* ``AntDirGymEnv``: r = d·v_x + healthy reward - control cost - contact cost, gymnasium's Ant-v5 terms and
  healthy termination (torso z ∉ [0.2, 1]) otherwise unchanged.

v_x is the envs' own ``info["x_velocity"]`` (HalfCheetah: Δqpos[0]/dt over one step of ``frame_skip`` physics
steps; Ant: Δx of the torso / dt). ``gymnasium.make("memrl_trl/HalfCheetahVel-v0", velocity=1.5)`` builds one
task (``import memrl_trl`` registers the ids, with ``max_episode_steps=1000``). ``gymnasium.make`` wraps the env
(``TimeLimit``, ``OrderEnforcing``, ``PassiveEnvChecker``) and gymnasium 1.x wrappers forward no custom method, so
the task is set through ``env.unwrapped.set_task(velocity=0.5)`` or ``env.get_wrapper_attr("set_task")(velocity=0.5)``;
in a vector env, ``venv.call("set_task", velocity=0.5)`` sets every copy's. The new task applies from the next step
on.
:class:`~memrl_trl.envs.locomotion.MujocoTaskEnv` steps many of them as one batched TorchRL env.
"""

from __future__ import annotations

import math
import numbers

from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

__all__ = ["AntDirGymEnv", "HalfCheetahDirGymEnv", "HalfCheetahVelGymEnv"]


def _finite(value, name: str) -> float:
    if not isinstance(value, numbers.Real) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number; got {value!r}.")
    return float(value)


class _OneParameterTask:
    """``set_task`` / ``get_task`` of a task given by one number, kept in the attribute named ``field``, and the
    task's reward: the env's own, with its forward term replaced by :meth:`forward` (``info["reward_forward"]``)."""

    field = ""

    def set_task(self, **task) -> None:
        if set(task) != {self.field}:
            raise TypeError(f"set_task takes one argument, {self.field}=...; got {sorted(task)}.")
        setattr(self, self.field, _finite(task[self.field], self.field))

    def get_task(self) -> dict:
        return {self.field: getattr(self, self.field)}

    def forward(self, x_velocity: float) -> float:
        raise NotImplementedError

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        forward = self.forward(info["x_velocity"])
        reward = reward - info["reward_forward"] + forward
        info["reward_forward"] = forward
        return obs, reward, terminated, truncated, info


class HalfCheetahVelGymEnv(_OneParameterTask, HalfCheetahEnv):
    """HalfCheetah running at a target velocity: r = -|v_x - velocity| - ctrl_cost_weight·‖a‖².

    Args:
        velocity: the task's target forward velocity v_goal (the benchmark draws it from U[0, 2]).
        ctrl_cost_weight: weight of ‖a‖² (0.05 in MAML, ProMP and pytorch-maml-rl; gymnasium's own is 0.1).
        **kwargs: the rest of gymnasium's ``HalfCheetahEnv`` arguments (``reset_noise_scale``, ``frame_skip``...).
    """

    field = "velocity"

    def __init__(self, velocity: float = 1.0, ctrl_cost_weight: float = 0.05, **kwargs):
        super().__init__(ctrl_cost_weight=ctrl_cost_weight, **kwargs)
        self.set_task(velocity=velocity)

    def forward(self, x_velocity: float) -> float:
        return -abs(x_velocity - self.velocity)


class HalfCheetahDirGymEnv(_OneParameterTask, HalfCheetahEnv):
    """HalfCheetah running forwards (d = +1) or backwards (d = -1): r = d·v_x - ctrl_cost_weight·‖a‖².

    Args:
        direction: the task's direction d (the benchmark uses d ∈ {-1, +1}; values in [-1, 1] scale the term).
        ctrl_cost_weight: weight of ‖a‖² (0.05 in MAML, ProMP and pytorch-maml-rl).
        **kwargs: the rest of gymnasium's ``HalfCheetahEnv`` arguments.
    """

    field = "direction"

    def __init__(self, direction: float = 1.0, ctrl_cost_weight: float = 0.05, **kwargs):
        super().__init__(ctrl_cost_weight=ctrl_cost_weight, **kwargs)
        self.set_task(direction=direction)

    def forward(self, x_velocity: float) -> float:
        return self.direction * x_velocity


class AntDirGymEnv(_OneParameterTask, AntEnv):
    """Ant running forwards or backwards along x: gymnasium's Ant-v5 reward with the forward term d·v_x.

    r = d·forward_reward_weight·v_x + healthy_reward - ctrl_cost_weight·‖a‖² - contact_cost_weight·‖clip(cfrc_ext)‖²,
    and the episode terminates when the torso's z leaves ``healthy_z_range`` (gymnasium's defaults: 1, 1, 0.5,
    5e-4, (0.2, 1.0)).

    Args:
        direction: the task's direction d ∈ {-1, +1}.
        **kwargs: gymnasium's ``AntEnv`` arguments (``ctrl_cost_weight``, ``include_cfrc_ext_in_observation``...).
    """

    field = "direction"

    def __init__(self, direction: float = 1.0, **kwargs):
        super().__init__(**kwargs)
        self.set_task(direction=direction)

    def forward(self, x_velocity: float) -> float:
        return self.direction * self._forward_reward_weight * x_velocity
