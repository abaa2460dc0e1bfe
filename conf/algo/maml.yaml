# MAML (second order): K plain-PG inner steps kept differentiable (DiCE surrogate for the inner trajectories),
# then w ← w + α ∇_w mean_i J̃_i(θ^K_i(w)). Uses the inner solver's K, β, ν; needs inner=sgd (optimizer: null).
_target_: memrl_trl.meta.MAML
_partial_: true
alpha: 0.1             # α, the meta step size on the meta-gradient
meta_batch_size: 2     # B, tasks per iteration (as MEMRL's paper setting)
meta_optimizer: null   # null: plain ascent step; or e.g. {_target_: torch.optim.Adam, _partial_: true}
