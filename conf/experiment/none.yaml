# @package _global_
# No preset: the groups' default options alone (conf/config.yaml's defaults list, the paper's values), with
# experiment=paper's T = 120 from the top level. `experiment=null` cannot express this in Hydra; this file does.
