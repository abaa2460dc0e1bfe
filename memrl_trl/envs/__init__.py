"""Task-parameterised environments and task distributions."""

from memrl_trl.envs.grid_navigation import ACTION_NAMES, ACTIONS, GridNavigationEnv, check_goals
from memrl_trl.envs.gym_grid import ENV_ID, GridNavigationGymEnv
from memrl_trl.envs.tasks import FixedTaskSampler, TaskSampler, UniformTaskSampler

__all__ = ["ACTIONS", "ACTION_NAMES", "ENV_ID", "GridNavigationEnv", "GridNavigationGymEnv", "check_goals",
           "FixedTaskSampler", "TaskSampler", "UniformTaskSampler"]
