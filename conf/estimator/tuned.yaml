# The recommended grid preset's estimator (experiment=tuned): eq. 8-9 with an unbiased leave-one-out baseline (the
# mean R^h of the other D - 1 trajectories) and an entropy bonus c·Ĥ (not in the paper): without it the pause action
# dies out before the estimator sees its value on the goal, and adapted policies bounce around it (≈ 0.7).
defaults:
  - paper
baseline: leave_one_out
entropy_coeff: 0.1
