# Second-order MAML on the peers' benchmarks: the preset's inner solver (one step of 0.1) differentiated through
# (DiCE; with estimator=peers the peers' surrogate), and Adam on the meta-gradient (MAML-TRPO: the trust region).
algo:
  alpha: 0.001   # Adam's learning rate: a third of the first-order methods', as the second-order meta-gradient
                 # is the noisier one (the screen behind it: docs/results/point_nav.md)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
