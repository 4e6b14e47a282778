# @package _global_
# A stronger recipe: batch-norm net with sensors, 4-frame stacks, mirror + colour + shift.
defaults:
  - override /network: strong
  - override /head: regression
  - override /augmentation: mirror_colour_shift
  - override /optimizer: adamw
env:
  frame_stack: 4
train:
  steps: 6000
task_name: strong_stack4
