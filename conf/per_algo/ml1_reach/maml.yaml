# Second-order MAML on Meta-World ML1 reach-v3: one inner step of 0.1 (the preset's inner), DiCE Hessian.
algo:
  alpha: 0.001   # Adam's learning rate on the meta-gradient, experiment=point_nav's (not tuned on Meta-World)
