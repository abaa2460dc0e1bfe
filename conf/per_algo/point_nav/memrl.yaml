algo:
  lam: 1.0
  alpha: 0.01
inner:
  steps: 3
