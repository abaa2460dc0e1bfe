# The recommended grid preset's inner solver (experiment=tuned): Adam on -F̃ (any first-order method may solve the
# inner problem, Section II-B) with K = 24 small steps (paper: plain ascent, K = 8, β = 0.02). k = 1 already switches
# to the task's side of the grid; the remaining steps sharpen the path and the pause on the goal.
defaults:
  - adam
steps: 24
beta: 0.005
