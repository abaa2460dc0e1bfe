# Second-order MAML on the peers' benchmarks: the preset's inner solver (one step of 0.1) differentiated through
# (DiCE; with estimator=peers the peers' surrogate), and Adam on the meta-gradient (MAML-TRPO: the trust region).
algo:
  alpha: 0.001   # Adam's learning rate: the best of point_nav's screen (docs/results/README.md)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
