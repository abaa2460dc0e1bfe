# Goals uniform over the grid, with a fixed train / held-out split: meta-train on the training cells and
# evaluate on held-out goals never seen in training.
_target_: memrl_trl.envs.UniformTaskSampler
size: ${env.size}
held_out_fraction: 0.2
split_seed: 0          # the split does not depend on the run's seed
num_eval_tasks: 8      # evaluate on the first 8 held-out goals (exact DP per goal is cheap; adaptation is not)
