# First-order MAML on HalfCheetah-Vel: one inner step of 0.1 (the preset's inner), as the peers.
algo:
  alpha: 0.003   # Adam's learning rate on mean_i ∇J̃_i(θ̃_i), as MEMRL's (not tuned on HalfCheetah)
  meta_optimizer:          # Adam on the meta-direction (MAML-TRPO: the trust-region step)
    _target_: torch.optim.Adam
    _partial_: true
