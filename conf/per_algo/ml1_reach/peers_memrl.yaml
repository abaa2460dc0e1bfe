# MEMRL's inner solver on Meta-World ML1 under inner=peers (another inner= takes that option's values).
steps: 2         # K = 2, the fewest that meta-learn (see regime/peers/peers_memrl.yaml): the simulator's steps
                 # dominate the cost, and each inner step is one more batch per task
