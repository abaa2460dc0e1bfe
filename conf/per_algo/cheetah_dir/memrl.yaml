# MEMRL on HalfCheetah-Dir (experiment=cheetah_dir): the values experiment=point_nav had before its sweep, not tuned
# on HalfCheetah.
algo:
  lam: 1.0       # λ: with β = 0.1 the proximal pull is a tenth of the distance to w per inner step
  alpha: 0.003   # Adam's learning rate on the envelope gradient mean_i λ(θ̃_i - w)
