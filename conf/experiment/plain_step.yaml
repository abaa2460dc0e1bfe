# @package _global_
# experiment=tuned with Algorithm 1's step 8 as written, w ← (1 - αλ)w + αλ·mean θ̃, instead of Adam on its
# direction (algo/memrl_plain_step.yaml: αλ = 0.5). Everything else is experiment=tuned's. Results:
# docs/results/grid.md (python experiments/seeds.py --experiment plain_step).
defaults:
  - tuned
  - override /algo: memrl_plain_step
