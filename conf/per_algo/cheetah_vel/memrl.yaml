# MEMRL on HalfCheetah-Vel (experiment=cheetah_vel): the values experiment=point_nav had before its sweep (λ = 1, Adam
# 0.003, K = 3, β = 0.1), not swept on HalfCheetah: three other settings scored no better on validation velocities
# (docs/results/cheetah_vel_peers.md).
algo:
  lam: 1.0       # λ: with β = 0.1 the proximal pull is a tenth of the distance to w per inner step
  alpha: 0.003   # Adam's learning rate on the envelope gradient mean_i λ(θ̃_i - w)
  meta_optimizer:          # Adam on the meta-direction (MAML-TRPO: the trust-region step)
    _target_: torch.optim.Adam
    _partial_: true
