# @package _global_
# experiment=tuned with Algorithm 1's step 8 as written, w ← (1 - αλ)w + αλ·mean θ̃, instead of Adam on its
# direction (algo/memrl_plain_step.yaml: αλ = 0.5, decaying to 0.05 over the last third of T = 300), on all 3 goals
# per meta-batch. Everything else is experiment=tuned's. Results:
# docs/results/grid.md (python experiments/seeds.py --experiment plain_step).
defaults:
  - tuned
  - override /algo: memrl_plain_step
iterations: 300      # T: at αλ = 0.5 every goal's adapted return still rose at t = 200 (0.92-0.96 on the lowest
                     # goal over 10 seeds) and levels off near 0.96 from t = 220 on (seeds 7 and 9)
algo:
  meta_batch_size: 3   # B: every goal in every meta-batch. Step 8 moves w halfway (αλ = 0.5) to the batch's mean θ̃;
                       # a batch of 2 of the 3 goals can pull w so far from the third that its episodes stop
                       # reaching it, J_i(w) ≈ 0, its gradient vanishes and no later step brings it back
                       # (docs/results/grid.md shows such a run)
