# reptile with experiment=ml1_reach's inner option (inner=peers); another inner= takes that option's values.
steps: 2       # K = 2, as MEMRL (with K = 1 Reptile's direction is a multitask gradient step)
beta: 0.1
