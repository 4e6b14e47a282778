# @package _global_
# The default recipe (DART demonstrations, mirror copies, network=fast, 3000 steps) with
# the multilabel_fine head (conf/head/multilabel_fine.yaml); measured in experiments/README.md (issue 15).
#   make train ARGS=experiment=multilabel_fine
defaults:
  - override /head: multilabel_fine
task_name: multilabel_fine
