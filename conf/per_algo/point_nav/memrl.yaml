# MEMRL on 2-D navigation (experiment=point_nav).
algo:
  lam: 1.0       # λ: the proximal pull λ(θ - w) is a tenth of the distance per inner step (βλ = 0.1), so the
                 # inner problem stays near w without cancelling the normalised gradient steps; λ = 0.5 and 2
                 # adapted about as well in a one-seed screen (150 iterations)
  alpha: 0.003   # Adam's learning rate on the envelope gradient mean_i λ(θ̃_i - w): with 0.01 the adapted return
                 # peaked near t = 100 and then fell (-10 to -20 by t = 500, one seed), 0.003 holds it (-10 at
                 # t = 350), 0.001 climbs more slowly
