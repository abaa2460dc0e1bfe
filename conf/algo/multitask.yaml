# Multi-task policy gradient on J(w) = mean_i J_i(w): no inner loop in training, adaptation only at evaluation.
_target_: memrl_trl.meta.MultiTask
_partial_: true
alpha: 0.1             # α, the step size on mean_i ∇̂J_i(w)
meta_batch_size: 2     # B, tasks per iteration
meta_optimizer: null   # null: plain ascent step; or a torch.optim partial
