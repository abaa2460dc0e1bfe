# Multi-task policy gradient on Meta-World ML1 reach-v3: no inner loop in training; adapted at evaluation with the preset's inner
# solver (K = 1, β = 0.1).
algo:
  alpha: 0.003   # Adam's learning rate on mean_i ∇J̃_i(w), as MEMRL's
