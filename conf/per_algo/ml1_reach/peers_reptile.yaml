# Reptile's inner solver on Meta-World ML1 under inner=peers: MEMRL's K (per_algo/ml1_reach/peers_memrl.yaml).
defaults:
  - /per_algo/ml1_reach/peers_memrl@_here_
