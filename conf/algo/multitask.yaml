# Multi-task policy gradient on J(w) = mean_i J_i(w): no inner loop in training, adaptation only at evaluation.
_target_: memrl_trl.meta.MultiTask
_partial_: true
alpha: 0.1             # α, the step size on mean_i ∇̂J_i(w)
meta_batch_size: 2     # B, tasks per iteration
gamma: ${gamma}
baseline: none         # "none", "leave_one_out" or "linear" (linear feature baseline, fitted leave-one-out)
gae_lambda: 1.0        # λ of GAE on the linear baseline (1: plain baseline; < 1 needs baseline: linear)
meta_optimizer: null   # null: plain ascent step; or a torch.optim partial
normalize_advantages: false   # true: pytorch-maml-rl's normalised estimator (step sizes free of reward units)
