# @package _global_
# experiment=recurrent_window with the frame stack's horizon: 4-step training sequences
# (32 per batch of 128) and a 4-frame window, rebuilt from zero at every step as training
# sees it (issue 15); measured in experiments/README.md.
#   make train ARGS=experiment=recurrent_short
defaults:
  - recurrent_window
train:
  sequence_length: 4
task_name: recurrent_short
