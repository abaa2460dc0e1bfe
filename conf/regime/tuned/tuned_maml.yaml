# MAML's inner solver under the preset's own inner option (inner=tuned, Adam steps): MAML differentiates through
# plain gradient-ascent steps, so it takes the paper's plain solver (inner/sgd.yaml, as under experiment=paper).
# Another inner= takes that option's values (inner=adam is refused).
defaults:
  - /inner/sgd@_here_
