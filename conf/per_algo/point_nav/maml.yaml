# Second-order MAML on 2-D navigation: one inner step of 0.1 (the preset's inner), the estimator=peers surrogate differentiated through the step (DiCE with estimator=paper).
algo:
  alpha: 0.001   # Adam's learning rate on the meta-gradient: 0.01 diverged within 200 iterations, 0.003 learned
                 # less than 0.001 in a one-seed screen
  meta_optimizer:          # Adam on the meta-direction (MAML-TRPO: the trust-region step)
    _target_: torch.optim.Adam
    _partial_: true
