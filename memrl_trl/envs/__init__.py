"""Task families (TorchRL envs whose batch runs several tasks side by side) and task distributions.

The contract every family meets is in :mod:`memrl_trl.envs.family`; importing this package registers the
gymnasium versions of the built-in families (``memrl_trl/GridNavigation-v0``, ``memrl_trl/PointNavigation-v0``,
``memrl_trl/HalfCheetahVel-v0``, ``memrl_trl/HalfCheetahDir-v0``, ``memrl_trl/AntDir-v0``).
"""

from memrl_trl.envs.family import env_facts, validate_tasks
from memrl_trl.envs.grid_navigation import ACTION_NAMES, ACTIONS, GridNavigationEnv, check_goals
from memrl_trl.envs.gym_grid import ENV_ID, GridNavigationGymEnv
from memrl_trl.envs.gym_point import POINT_ENV_ID, PointNavigationGymEnv
from memrl_trl.envs.locomotion import AntDirEnv, HalfCheetahDirEnv, HalfCheetahVelEnv, MujocoTaskEnv
from memrl_trl.envs.locomotion import register as _register_locomotion
from memrl_trl.envs.point_navigation import PointNavigationEnv
from memrl_trl.envs.tasks import BoxTaskSampler, DiscreteTaskSampler, FixedTaskSampler, TaskSampler, UniformTaskSampler

__all__ = ["ACTIONS", "ACTION_NAMES", "AntDirEnv", "BoxTaskSampler", "DiscreteTaskSampler", "ENV_ID",
           "FixedTaskSampler", "GridNavigationEnv", "GridNavigationGymEnv", "HalfCheetahDirEnv", "HalfCheetahVelEnv",
           "MujocoTaskEnv", "POINT_ENV_ID", "PointNavigationEnv", "PointNavigationGymEnv",
           "TaskSampler", "UniformTaskSampler", "check_goals", "env_facts", "validate_tasks"]

_register_locomotion()
