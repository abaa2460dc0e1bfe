# Reptile on the peers' benchmarks: MEMRL's inner solver without the proximal term, and Adam on its direction.
algo:
  epsilon: 0.003 # ε, Adam's learning rate on mean_i θ̃_i - w: MEMRL's α (regime/peers/memrl.yaml)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
