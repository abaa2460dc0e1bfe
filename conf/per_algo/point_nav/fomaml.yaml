# First-order MAML on 2-D navigation: one inner step of 0.1 (the preset's inner).
algo:
  alpha: 0.003   # Adam's learning rate on mean_i ∇J̃_i(θ̃_i), as MEMRL's (0.01 also peaked early, then fell)
  meta_optimizer:          # Adam on the meta-direction (MAML-TRPO: the trust-region step)
    _target_: torch.optim.Adam
    _partial_: true
