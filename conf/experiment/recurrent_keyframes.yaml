# @package _global_
# experiment=recurrent_stops (the windowed GRU on forced-stop demonstrations) with keyframe
# weighting, as experiment=keyframes is for the single frame: memory makes the previous action
# easy to copy, and the weighting makes copying cost (issue 15); measured in experiments/README.md.
#   make train ARGS=experiment=recurrent_keyframes
defaults:
  - recurrent_stops
train:
  keyframe_weight: 1.0
task_name: recurrent_keyframes
