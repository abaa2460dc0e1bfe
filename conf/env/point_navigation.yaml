# MAML's 2-D navigation (Finn et al. 2017, Section 5.3; pytorch-maml-rl's 2DNavigation): a point starts at (0, 0),
# actions are velocities clipped to [-0.1, 0.1]², s' = s + a, reward -‖s' - g‖₂. num_tasks and seed are filled in
# by the trainer (meta_batch_size tasks for training, every evaluation task for evaluation).
_target_: memrl_trl.envs.PointNavigationEnv
_partial_: true
num_trajectories: 20   # D: trajectories per task and inner step (pytorch-maml-rl: 20)
horizon: 100           # H (pytorch-maml-rl: 100)
max_action: 0.1        # the clip box of the actions
goal_tolerance: null   # null: every episode lasts H steps; 0.01: pytorch-maml-rl's early end at the goal
device: ${device}
