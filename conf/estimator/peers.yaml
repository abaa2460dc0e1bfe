# pytorch-maml-rl's reinforce_loss exactly (maml_rl/utils/reinforcement_learning.py, episode.py, baseline.py):
# advantages from the returns-to-go G_h = Σ_{l≥h} γ^{l-h} r_l minus the linear feature baseline fitted on the same
# batch, GAE(γ, 1), standardised per task over the valid steps, the loss the mean over episodes of each episode's
# mean over its valid steps. Biased (the baseline and the normalisation see the batch itself), low variance, and
# what the peers' step sizes (inner 0.1, max KL 0.01) were tuned for. Tested: tests/objectives/test_peers_estimator.py.
defaults:
  - paper
weights: advantage
baseline: linear
baseline_fit: in_sample
normalize_advantages: true
