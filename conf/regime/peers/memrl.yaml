# MEMRL on the peers' benchmarks (no preset swept these values except point_nav, per_algo/point_nav/): Adam on step
# 8's direction, as experiment=tuned, since the plain step w ← (1 - αλ)w + αλ·mean θ̃ moves all parameters alike.
algo:
  lam: 1.0       # λ: with the peers' β = 0.1 the proximal pull is a tenth of the distance to w per inner step
  alpha: 0.003   # Adam's learning rate on the envelope gradient mean_i λ(θ̃_i - w)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
