# First-order MAML on the peers' benchmarks: the preset's inner solver (one step of 0.1, as the peers) and Adam on
# mean_i ∇J̃_i(θ̃_i), so that it differs from MEMRL only in its meta-direction.
algo:
  alpha: 0.003   # Adam's learning rate, MEMRL's (regime/peers/memrl.yaml)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
