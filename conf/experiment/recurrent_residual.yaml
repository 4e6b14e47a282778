# @package _global_
# Memory that starts as no memory (issue 15): a trained experiment=bend_stops single frame,
# frozen, plus a GRU whose correction to its scores is zero at the start
# (conf/network/gru_residual.yaml), trained on the same demonstrations with
# experiment=recurrent_history_dropout's sequences (32 of 4 steps, history dropout 0.5),
# driven over a 4-frame window, its checkpoint chosen by driving. Two commands: the single
# frame, then this on it:
#   make train ARGS="experiment=bend_stops train.checkpoint=driving"
#   make train ARGS="experiment=recurrent_residual train.frame_from=<that run's directory>"
# Correcting every score it lowered the gas: 931.0 against its frame's 932.7 on the
# benchmark (training seed 3); experiment=recurrent_residual_pedals corrects the steering
# only (experiments/README.md, session 24).
defaults:
  - bend_stops
  - override /network: gru_residual
network:
  window: 4
train:
  batch_size: 128
  sequence_length: 4
  history_dropout: 0.5
  checkpoint: driving
task_name: recurrent_residual
