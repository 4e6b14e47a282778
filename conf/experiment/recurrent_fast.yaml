# @package _global_
# The default recipe (DART demonstrations, mirror copies, 3000 steps) with memory: the
# fast encoder + a GRU (conf/network/gru_fast.yaml), single gray frames, 8 sequences of
# 16 consecutive steps per batch; the hidden state is carried across each episode.
#   make train ARGS=experiment=recurrent_fast
defaults:
  - recurrent
  - override /network: gru_fast
task_name: recurrent_fast
