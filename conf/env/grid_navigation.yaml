# The paper's 11×11 navigation grid (Section IV). num_tasks and seed are filled in by the trainer
# (meta_batch_size tasks for training, every evaluation goal for evaluation).
_target_: memrl_trl.envs.GridNavigationEnv
_partial_: true
num_trajectories: 10   # D: trajectories per task and inner step (paper: 10)
size: 5                # cells {-5..5}² (paper: 11×11)
horizon: 20            # H, open in the paper: a goal is at most 8 moves from the centre and 18 from a corner,
                       # so 20 steps reach it from every start; also the size used in benchmarks
start: uniform         # the paper's text: each episode starts "from some random point" (Section IV), here a cell
                       # drawn uniformly per episode (the exact J averages over the 121 starts). Its Figure 1
                       # draws one start triangle, which reads as one such draw; [0, 0] (a fixed start at the
                       # centre) gives that picture, one greedy path per adapted policy
device: ${device}      # the run's top-level device
