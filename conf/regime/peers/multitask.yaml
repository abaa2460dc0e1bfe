# Multi-task policy gradient on the peers' benchmarks: no inner loop in training; adapted at evaluation with the
# preset's inner solver (K = 1, β = 0.1).
algo:
  alpha: 0.003   # Adam's learning rate on mean_i ∇J̃_i(w), MEMRL's (regime/peers/memrl.yaml)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
