# @package _global_
# The peers' benchmarks (experiment=point_nav, cheetah_vel, cheetah_dir, ml1_reach): the Gaussian-policy presets
# with the peers' one inner step (inner=peers). Their algorithms share the values in regime/peers/<algo>.yaml
# (conf/config.yaml says how they are picked); a preset's own differences are in per_algo/<preset>/.
