# MEMRL as the recommended grid preset runs it (experiment=tuned): Algorithm 1 with the paper's λ = 2 and B = 2,
# and the choices the paper leaves free set so that adaptation works (experiments/results/tuned_exploration.md).
# Two of them change the algorithm as written; the README lists them. Its estimator (leave-one-out baseline, entropy
# bonus) is estimator/tuned.yaml.
defaults:
  - memrl
alpha: 0.003              # the meta-optimizer's learning rate on -λ(θ̃ - w) (paper: α = 0.1 in the plain step)
meta_optimizer:           # Adam on the meta-gradient λ(θ̃ - w) of step 8 instead of w ← (1 - αλ)w + αλ·mean θ̃
  _target_: torch.optim.Adam   # (not the paper's step 8): per-parameter step sizes, so tasks whose J̃ is still
  _partial_: true              # flat are not drowned out by the others
