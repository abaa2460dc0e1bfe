# Second-order MAML on HalfCheetah-Vel: one inner step of 0.1 (the preset's inner), DiCE Hessian.
algo:
  alpha: 0.001   # Adam's learning rate on the meta-gradient, experiment=point_nav's (not tuned on HalfCheetah)
  meta_optimizer:          # Adam on the meta-direction (MAML-TRPO: the trust-region step)
    _target_: torch.optim.Adam
    _partial_: true
