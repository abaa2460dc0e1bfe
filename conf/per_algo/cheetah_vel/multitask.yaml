# Multi-task policy gradient on HalfCheetah-Vel: no inner loop in training; adapted at evaluation with the preset's inner
# solver (K = 1, β = 0.1).
algo:
  alpha: 0.003   # Adam's learning rate on mean_i ∇J̃_i(w), as MEMRL's
  meta_optimizer:          # Adam on the meta-direction (MAML-TRPO: the trust-region step)
    _target_: torch.optim.Adam
    _partial_: true
