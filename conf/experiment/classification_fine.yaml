# @package _global_
# The default recipe (DART demonstrations, mirror copies, network=fast, 3000 steps) with
# the classification_fine head (conf/head/classification_fine.yaml); measured in experiments/README.md (issue 15).
#   make train ARGS=experiment=classification_fine
defaults:
  - override /head: classification_fine
task_name: classification_fine
