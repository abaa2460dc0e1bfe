# MEMRL's inner solver on 2-D navigation under inner=peers, from the same sweep (docs/results/point_nav_sweep.md);
# another inner= takes that option's values.
steps: 2         # K
beta: 0.25       # β
