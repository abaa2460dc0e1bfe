# MEMRL as experiment=tuned runs it, but with Algorithm 1's step 8 as written: w ← (1 - αλ)w + αλ·mean θ̃
# (experiment=plain_step). αλ = 0.5 here (paper: α = 0.1, αλ = 0.2). On seed 0, αλ = 0.2 left the goals at
# 0.47-0.80 after 120 iterations, αλ = 0.5 put every goal above 0.97, and αλ = 1 (w ← mean θ̃) left one at 0.89.
defaults:
  - memrl_tuned
meta_optimizer: null
alpha: 0.25
