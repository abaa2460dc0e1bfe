# reptile with experiment=point_nav's inner option (inner=peers); another inner= takes that option's values.
steps: 3       # K = 3, as MEMRL (with K = 1 Reptile's direction is a multitask gradient step)
beta: 0.1
