# @package _global_
# The course exercise as set: small net, keyboard classes, gray frames, no history.
defaults:
  - override /network: small
  - override /head: classification
  - override /augmentation: none
data:
  noise:            # clean demonstrations: the exercise records no DART noise
    steer: 0.0
    correlation: 0.0
task_name: exercise
