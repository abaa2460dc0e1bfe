# Sampled evaluation (any family): discounted and undiscounted returns of fresh episodes of w and of θ̃_i, with
# Student-t 95% confidence intervals. env, policy, gamma and seed come from the run.
_target_: memrl_trl.evaluators.SampledEvaluator
_partial_: true
repeats: 3             # R independent adaptation draws per task; the CIs are over their means
episodes: null         # fresh episodes per task and scored point; null: the env's num_trajectories D
curve: true            # score every inner iterate θ^k (return against k); false: only w and θ̃
adapted_step: null     # null: "adapted" is θ̃ after the algorithm's K steps; k: after its first k steps (peers: 1)
