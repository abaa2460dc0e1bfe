# memrl with experiment=point_nav's inner option (inner=peers); another inner= takes that option's values.
steps: 3       # K = 3: with K = 1 plain ascent, step 8 is the multitask gradient (docs: the K = 1 remark),
               # so meta-learning needs K >= 2; 3 steps of the peers' size 0.1
beta: 0.1
