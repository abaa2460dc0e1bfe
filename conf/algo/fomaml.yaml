# First-order MAML: θ̃ from the inner solver (detached), then w ← w + α mean_i ∇̂J_i(θ̃_i) on a fresh outer batch.
_target_: memrl_trl.meta.FOMAML
_partial_: true
alpha: 0.1             # α, the meta step size
meta_batch_size: 2     # B, tasks per iteration
meta_optimizer: null   # null: plain ascent step; or a torch.optim partial
