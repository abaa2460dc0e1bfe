# MEMRL on the peers' benchmarks: the values point_nav had before its sweep (its swept ones: per_algo/point_nav/),
# not tuned on the others. Adam on step 8's direction, as experiment=tuned (algo/memrl_tuned.yaml says why).
algo:
  lam: 1.0       # λ: with the peers' β = 0.1 the proximal pull is a tenth of the distance to w per inner step
  alpha: 0.003   # Adam's learning rate on the envelope gradient mean_i λ(θ̃_i - w)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
