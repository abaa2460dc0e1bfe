# The paper's estimator (eq. 8-9): g_i(τ) = Σ_h ∇log π(a_h|s_h) R^h, R^h = Σ_{l≥h} γ^l r_l with γ^l from the
# episode start, the mean over the D trajectories. One component, handed to every algorithm of the run
# (memrl_trl/objectives/estimators.py); swap it with estimator=peers, or change one value, estimator.baseline=linear.
_target_: memrl_trl.objectives.Estimator
gamma: ${gamma}
weights: discounted        # discounted: the paper's γ^h R^h weights; advantage: G_h - b_h discounted from step h
baseline: none             # none (paper), leave_one_out (mean return of the other D - 1) or linear (feature regression)
baseline_fit: leave_one_out   # the linear baseline fitted on the other D - 1 trajectories (unbiased) or in_sample
gae_lambda: 1.0            # λ of GAE on the linear baseline (1: the plain baseline; < 1 needs baseline: linear)
normalize_advantages: false   # true: standardise per task, mean over each episode's steps (step sizes free of units)
entropy_coeff: 0.0         # c: entropy bonus c·Ĥ on the sampled states (not in the paper; MAML refuses it)
