# HalfCheetah-Vel's task distribution: target velocities v_goal ~ U[0, 2] (MAML, pytorch-maml-rl; ProMP: U[0, 3]).
# Every meta-batch draws fresh velocities; evaluation uses num_eval_tasks held-out velocities drawn once from
# split_seed.
_target_: memrl_trl.envs.BoxTaskSampler
velocity:
  low: [0.0]
  high: [2.0]
num_eval_tasks: 10
split_seed: 0
num_train_tasks: null  # null: fresh velocities every meta-batch; N: a fixed pool of N training velocities
