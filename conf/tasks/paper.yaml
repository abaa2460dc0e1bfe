# The paper's 3 goal tasks. Their coordinates are not given in the paper: these three are well spread
# (one per quadrant-ish direction, 8, 7 and 6 moves from the centre), so one meta-policy cannot be
# near-optimal for all of them without adapting.
_target_: memrl_trl.envs.FixedTaskSampler
goal: [[4, 4], [-4, 3], [2, -4]]   # field "goal" of the grid's task spec; checked against the grid before the run
