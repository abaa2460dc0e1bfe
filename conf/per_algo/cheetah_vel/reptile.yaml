# Reptile on HalfCheetah-Vel: MEMRL's inner solver without the proximal term.
algo:
  epsilon: 0.003 # Adam's learning rate on mean_i θ̃_i - w, as MEMRL's
