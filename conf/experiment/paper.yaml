# @package _global_
# The paper's literal experiment (Section IV): MEMRL (Algorithm 1 as written) on the 11×11 grid with 3 goal tasks.
# Values the paper gives: K=8, λ=2, α=0.1, β=0.02, γ=0.99, B=2, D=10, plain-gradient inner solver: the groups'
# default options, with the start its text gives ("from some random point": env.start=uniform, env/). Values it
# leaves open are set in the groups with the reason: H=20 (env/),
# hidden width 64 (policy/), the goal coordinates (tasks/paper.yaml), T=120 iterations (its Figure 1).
# `algo=maml|fomaml|reptile|multitask` runs a baseline in the paper's setting.
defaults:
  - override /tasks: paper
  - override /inner: sgd
  - override /policy: mlp
  - override /algo: memrl

iterations: 120