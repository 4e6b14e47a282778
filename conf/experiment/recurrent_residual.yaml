# @package _global_
# Memory that starts as no memory (issue 15): a trained experiment=bend_stops single frame,
# frozen, plus a GRU whose correction to its scores is zero at the start
# (conf/network/gru_residual.yaml), trained on the same demonstrations with
# experiment=recurrent_history_dropout's sequences (32 of 4 steps, history dropout 0.5) and
# driven over a 4-frame window. Two commands: the single frame, then this on it:
#   make train ARGS="experiment=bend_stops"
#   make train ARGS="experiment=recurrent_residual train.frame_from=<that run's directory>"
defaults:
  - bend_stops
  - override /network: gru_residual
network:
  window: 4
train:
  batch_size: 128
  sequence_length: 4
  history_dropout: 0.5
task_name: recurrent_residual
