# @package _global_
# No per-algorithm values: every algorithm runs with its own option's values (conf/algo/<algo>.yaml) and the
# preset's inner solver. The regime of experiment=paper and experiment=none.
