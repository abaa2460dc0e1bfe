# 2-D navigation's task distribution: goals uniform in [-0.5, 0.5]² (as pytorch-maml-rl). Every meta-batch draws
# fresh goals; evaluation uses num_eval_tasks held-out goals drawn once from split_seed (distinct from every
# training draw with probability 1).
_target_: memrl_trl.envs.BoxTaskSampler
goal:
  low: [-0.5, -0.5]
  high: [0.5, 0.5]
num_eval_tasks: 20
split_seed: 0
num_train_tasks: null  # null: fresh goals every meta-batch; N: a fixed pool of N training goals
