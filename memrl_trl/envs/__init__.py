"""Task families (TorchRL envs whose batch runs several tasks side by side) and task distributions.

The contract every family meets is in :mod:`memrl_trl.envs.family`. ``import memrl_trl`` (which importing this
package implies) registers the gymnasium versions of the built-in families (``memrl_trl/GridNavigation-v0``,
``memrl_trl/PointNavigation-v0``, ``memrl_trl/HalfCheetahVel-v0``, ``memrl_trl/HalfCheetahDir-v0``,
``memrl_trl/AntDir-v0``; :data:`memrl_trl.GYM_IDS`). gymnasium's wrappers hide their ``set_task``: call it as
``env.unwrapped.set_task(...)`` (see :mod:`memrl_trl.envs.gym_grid`).
"""

from memrl_trl.envs.family import env_facts, validate_tasks
from memrl_trl.envs.grid_navigation import ACTION_NAMES, ACTIONS, GridNavigationEnv, check_goals
from memrl_trl.envs.gym_grid import ENV_ID, GridNavigationGymEnv
from memrl_trl.envs.gym_point import POINT_ENV_ID, PointNavigationGymEnv
from memrl_trl.envs.locomotion import AntDirEnv, HalfCheetahDirEnv, HalfCheetahVelEnv, MujocoTaskEnv
from memrl_trl.envs.point_navigation import PointNavigationEnv
from memrl_trl.envs.tasks import BoxTaskSampler, DiscreteTaskSampler, FixedTaskSampler, TaskSampler, UniformTaskSampler

__all__ = ["ACTIONS", "ACTION_NAMES", "AntDirEnv", "BoxTaskSampler", "DiscreteTaskSampler", "ENV_ID",
           "FixedTaskSampler", "GridNavigationEnv", "GridNavigationGymEnv", "HalfCheetahDirEnv", "HalfCheetahVelEnv",
           "MujocoTaskEnv", "POINT_ENV_ID", "PointNavigationEnv", "PointNavigationGymEnv",
           "TaskSampler", "UniformTaskSampler", "check_goals", "env_facts", "validate_tasks"]
