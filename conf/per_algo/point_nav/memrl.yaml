# MEMRL on 2-D navigation (experiment=point_nav), from the sweep of experiments/point_nav_sweep.py (training goals
# only; docs/results/point_nav_sweep.md). K and β: per_algo_inner/point_nav/peers/memrl.yaml.
algo:
  lam: 1.0       # λ: with β = 0.2 the proximal pull λ(θ - w) takes a fifth of the distance to w per inner step
  alpha: 0.003   # Adam's learning rate on the envelope gradient mean_i λ(θ̃_i - w)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
