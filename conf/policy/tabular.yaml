# Tabular softmax policy: one free logit per cell and action, π(a|s) = softmax(θ[s, :]). Not the paper's MLP;
# its J_i is globally smooth (bounded ∇²J_i), the setting of Theorem 1 (experiments/theorem1.py).
# num_actions and obs_scale (the grid half-width) come from the env.
_target_: memrl_trl.modules.make_tabular_policy
num_actions: ???
obs_scale: ???
init_std: 0.0               # initial logits ~ N(0, init_std²); 0 is the uniform policy
distribution: inverse_cdf
