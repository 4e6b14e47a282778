# @package _global_
# experiment=stops with keyframe weighting (train.keyframe_weight, carbc/learning/training_data.py:
# keyframe_weights): each frame's loss weighted by how much the expert's label changes there, so
# the frames where it starts or stops braking count most (against copying the previous action;
# issue 15); measured in experiments/README.md.
#   make train ARGS=experiment=keyframes
defaults:
  - stops
train:
  keyframe_weight: 1.0
task_name: keyframes
