# MEMRL's inner solver under the regime's own inner option (inner=peers: K = 1 plain step of β = 0.1); another
# inner= takes that option's values. β stays the peers' 0.1.
steps: 3         # K: with K = 1 plain ascent step 8 is the multitask gradient, so meta-learning needs K >= 2
