# @package _global_
# Memory instead of frame stacks: the small conv stack + a GRU (conf/network/gru.yaml),
# single gray frames, trained on 8 sequences of 16 consecutive steps per batch; the
# hidden state is carried across each evaluation episode.
#   make train ARGS=experiment=recurrent
defaults:
  - override /network: gru
env:
  frame_stack: 1
train:
  batch_size: 128
  sequence_length: 16
task_name: recurrent
