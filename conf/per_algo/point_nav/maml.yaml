# Second-order MAML on 2-D navigation: one inner step of 0.1 (the preset's inner), DiCE Hessian.
algo:
  alpha: 0.001   # Adam's learning rate on the meta-gradient: 0.01 diverged within 200 iterations, 0.003 learned
                 # less than 0.001 in a one-seed screen
