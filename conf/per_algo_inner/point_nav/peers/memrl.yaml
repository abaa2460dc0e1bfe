# memrl with experiment=point_nav's inner option (inner=peers); another inner= takes that option's values.
steps: 2       # K = 2: with K = 1 plain ascent, step 8 is the multitask gradient, so meta-learning needs K >= 2
beta: 0.25     # the sweep's β (docs/results/point_nav_sweep.md): 0.2 scored 0.4 lower on three seeds, within noise
