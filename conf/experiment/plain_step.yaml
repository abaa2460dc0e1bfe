# @package _global_
# experiment=tuned with Algorithm 1's step 8 as written, w ← (1 - αλ)w + αλ·mean θ̃, instead of Adam on its
# direction (algo/memrl_plain_step.yaml: αλ = 0.5), on all 3 goals per meta-batch. Everything else is
# experiment=tuned's. Results:
# docs/results/grid.md (python experiments/seeds.py --experiment plain_step).
defaults:
  - tuned
  - override /algo: memrl_plain_step
algo:
  meta_batch_size: 3   # B: every goal in every meta-batch. Step 8 moves w halfway (αλ = 0.5) to the batch's mean θ̃;
                       # a batch of 2 of the 3 goals can pull w so far from the third that its episodes stop
                       # reaching it, J_i(w) ≈ 0, its gradient vanishes and no later step brings it back
                       # (docs/results/grid.md shows such a run)
