# MAML-TRPO (Finn et al. 2017; pytorch-maml-rl's metalearners/maml_trpo.py): second-order MAML whose meta-step is a
# trust-region step on the post-adaptation surrogate (importance ratios), by conjugate gradient on Hessian-vector
# products of the mean KL, scaled to max_kl, then a backtracking line search. K, β from the inner solver (inner=peers:
# one step of 0.1); needs inner=sgd-like plain steps. The trust region's values are pytorch-maml-rl's.
_target_: memrl_trl.meta.MAMLTRPO
_partial_: true
meta_batch_size: 2     # B, tasks per iteration (pytorch-maml-rl: 20 on 2-D navigation, 40 on HalfCheetah)
max_kl: 0.01           # δ, the bound on the mean KL of the adapted policies before and after the step
cg_iters: 10           # conjugate-gradient iterations
cg_damping: 1.0e-5     # damping d of (H + dI) x = g
ls_max_steps: 15       # line-search steps before the step is given up (w unchanged)
ls_backtrack_ratio: 0.8   # the step shrinks by this factor at each line-search step
