# Meta-World ML1's split (env=metaworld_ml1): meta-train on the benchmark's 50 train tasks (task_id 0-49, sampled
# without replacement per meta-batch, so algo.meta_batch_size <= 50) and evaluate on its held-out test tasks
# (task_id 50-99).
_target_: memrl_trl.envs.metaworld.MetaWorldTaskSampler
num_eval_tasks: 10     # the first 10 test tasks (independent draws of the benchmark); null: all 50
eval_split: test       # test: ML1's held-out tasks; train: evaluate on training tasks
