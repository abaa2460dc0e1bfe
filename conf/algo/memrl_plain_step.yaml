# MEMRL as experiment=tuned runs it, but with Algorithm 1's step 8 as written: w ← (1 - αλ)w + αλ·mean θ̃
# (experiment=plain_step). αλ = 0.5 here (paper: α = 0.1, αλ = 0.2): the best of the three values screened in
# docs/results/grid.md (0.2, 0.5, 1), the only one that brought every goal above 0.95.
defaults:
  - memrl_tuned
meta_optimizer: null
alpha: 0.25
alpha_final: 0.025     # αλ from 0.5 down to 0.05 over the last third of the T iterations (alpha_decay_start): at
alpha_decay_start: 0.667  # αλ = 0.5 each step moves w halfway to one batch's mean θ̃, so the last w carries that
                       # batch's noise; the decay averages the last iterates (docs/results/grid.md)
