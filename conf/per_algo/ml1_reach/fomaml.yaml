# First-order MAML on Meta-World ML1 reach-v3: one inner step of 0.1 (the preset's inner), as the peers.
algo:
  alpha: 0.003   # Adam's learning rate on mean_i ∇J̃_i(θ̃_i), as MEMRL's (not tuned on Meta-World)
