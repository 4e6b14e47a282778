# @package _global_
# The default recipe (DART demonstrations, mirror copies, network=fast, regression, 3000
# steps) with 4 stacked gray frames; measured in experiments/README.md (issue 15).
#   make train ARGS=experiment=stack4
env:
  frame_stack: 4
task_name: stack4
