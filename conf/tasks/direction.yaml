# Forwards or backwards (HalfCheetah-Dir, Ant-Dir): d ∈ {-1, +1}. Both directions are trained on and evaluated
# on (two tasks leave nothing to hold out), so set algo.meta_batch_size <= 2 and carry the batch in
# env.num_trajectories.
_target_: memrl_trl.envs.DiscreteTaskSampler
direction: [[-1.0], [1.0]]   # one [1]-shaped value per task
held_out_fraction: 0.0
