# Reptile on Meta-World ML1 reach-v3: MEMRL's inner solver without the proximal term.
algo:
  epsilon: 0.003 # Adam's learning rate on mean_i θ̃_i - w, as MEMRL's
inner:
  steps: 2       # K = 2, as MEMRL (with K = 1 Reptile's direction is a multitask gradient step)
  beta: 0.1
