# @package _global_
# The paper's literal experiment (Section IV): MEMRL on the 11×11 grid with 3 goal tasks.
# Values the paper gives: K=8, λ=2, α=0.1, β=0.02, γ=0.99, B=2, D=10, plain-gradient inner solver.
# Values it leaves open are set in the groups with the reason: H=20 and the centre start (env/),
# hidden width 64 (policy/), the goal coordinates (tasks/paper.yaml), T=120 iterations (its Figure 1).
defaults:
  - override /tasks: paper
  - override /inner: sgd
  - override /algo: memrl

gamma: 0.99
iterations: 120
env:
  num_trajectories: 10
  size: 5
# Only the keys every algorithm shares are set here, so `algo=maml|fomaml|reptile|multitask` runs a baseline
# in the paper's setting; MEMRL's λ=2 and α=0.1 are the defaults of algo/memrl.yaml.
algo:
  meta_batch_size: 2
  baseline: none
  meta_optimizer: null
inner:
  steps: 8
  beta: 0.02
  nu: 0.0
