# The paper's 11×11 navigation grid (Section IV). num_tasks and seed are filled in by the trainer
# (meta_batch_size tasks for training, every evaluation goal for evaluation).
_target_: memrl_trl.envs.GridNavigationEnv
_partial_: true
num_trajectories: 10   # D: trajectories per task and inner step (paper: 10)
size: 5                # cells {-5..5}² (paper: 11×11)
horizon: 20            # H, open in the paper: the farthest goal is 8 moves from the start, so 20 steps
                       # leave time to reach it and collect reward there; also the size used in benchmarks
start: [0, 0]          # open in the paper: a fixed start at the centre, so that the greedy path of each
                       # adapted policy is one line, as drawn in the paper's Figure 1; or "uniform"
device: ${device}      # the run's top-level device
