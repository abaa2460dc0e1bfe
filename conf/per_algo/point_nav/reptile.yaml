algo:
  epsilon: 0.01
inner:
  steps: 3
