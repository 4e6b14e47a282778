# @package _global_
# The course exercise as set: small net, keyboard classes, gray frames, no history.
defaults:
  - override /network: small
  - override /head: classification
  - override /augmentation: none
task_name: exercise
