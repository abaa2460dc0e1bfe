# First-order MAML: θ̃ from the inner solver (detached), then w ← w + α mean_i ∇̂J_i(θ̃_i) on a fresh outer batch.
_target_: memrl_trl.meta.FOMAML
_partial_: true
alpha: 0.1             # α, the meta step size
meta_batch_size: 2     # B, tasks per iteration
gamma: ${gamma}
baseline: none         # "none", "leave_one_out" or "linear" (linear feature baseline, fitted leave-one-out)
gae_lambda: 1.0        # λ of GAE on the linear baseline (1: plain baseline; < 1 needs baseline: linear)
meta_optimizer: null   # null: plain ascent step; or a torch.optim partial
normalize_advantages: false   # true: pytorch-maml-rl's normalised estimator (step sizes free of reward units)
