algo:
  alpha: 0.01
