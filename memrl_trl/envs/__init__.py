"""Task-parameterised environments and task distributions."""

from memrl_trl.envs.grid_navigation import ACTION_NAMES, ACTIONS, GridNavigationEnv, check_goals
from memrl_trl.envs.tasks import FixedTaskSampler, TaskSampler, UniformTaskSampler

__all__ = ["ACTIONS", "ACTION_NAMES", "GridNavigationEnv", "check_goals",
           "FixedTaskSampler", "TaskSampler", "UniformTaskSampler"]
