# Exact evaluation (tabular families only, e.g. the grid): J_i(w) and J_i(θ̃_i) by dynamic programming, J*_i by
# value iteration, so returns are reported normalized, J_i / J*_i. env, policy, gamma and seed come from the run.
_target_: memrl_trl.evaluators.ExactEvaluator
_partial_: true
repeats: 3             # R independent adaptation draws per evaluation task, averaged (one draw misread a task by
                       # up to 0.07); draw 0 is the run's own stream, so training does not depend on R
curve: true            # also score every inner iterate θ^k (figures/adaptation.png); one DP per k
adapted_step: null     # null: θ̃ after the algorithm's K steps; k: after its first k steps
