# MEMRL on 2-D navigation (experiment=point_nav), from the sweep of experiments/point_nav_sweep.py (validation goals
# only, never the held-out goals of the headline; docs/results/point_nav.md). K and β:
# per_algo_inner/point_nav/peers/memrl.yaml.
algo:
  lam: 2.0       # λ: the paper's; 0.5, 1 and 4 scored within 0.8 of it on one seed, 4 within 0.3 on three
  alpha: 0.003   # Adam's learning rate on the envelope gradient mean_i λ(θ̃_i - w): the best of the three-seed round
                 # (0.005: -0.8 at β = 0.25; 0.01 at λ = 1: -5 on one seed)
  meta_optimizer:
    _target_: torch.optim.Adam
    _partial_: true
