# Reptile's inner solver under inner=peers (another inner= takes that option's values): MEMRL's K
# (peers_memrl.yaml), since with K = 1 Reptile's direction is a multitask gradient step.
defaults:
  - /regime/peers/peers_memrl@_here_
