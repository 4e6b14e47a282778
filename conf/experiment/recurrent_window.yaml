# @package _global_
# experiment=recurrent_fast driven as it trains (network.window, carbc/learning/networks.py:
# WindowedMemory): at every step the GRU's state is rebuilt from zero over the episode's
# last train.sequence_length frames. Training is the same as recurrent_fast's, weight for
# weight; measured in experiments/README.md (issue 15).
#   make train ARGS=experiment=recurrent_window
defaults:
  - recurrent_fast
network:
  window: ${train.sequence_length}
task_name: recurrent_window
