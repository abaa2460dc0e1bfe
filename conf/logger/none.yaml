# @package _global_
# No metric logging (summary.json, figures and checkpoints are still written).
logger: null
