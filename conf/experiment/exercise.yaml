# @package _global_
# The course exercise as set: small net, keyboard classes, gray frames, no history, clean
# demonstrations (no DART noise), no mirrored copies.
#   make train ARGS=experiment=exercise
defaults:
  - override /network: small
  - override /head: classification
  - override /augmentation: none
data:
  noise:            # clean demonstrations: the exercise records no DART noise
    steer: 0.0
    correlation: 0.0
task_name: exercise
