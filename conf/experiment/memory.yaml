# @package _global_
# Memory on a trained single frame, the recipe where memory drives at least as well as its
# single frame (experiments/README.md: 932.8 on the benchmark over three training seeds,
# against their single frames' 931.6). The single frame of experiment=bend_stops, frozen
# (network=gru_residual, train.frame_from), plus a GRU over its last hidden layer whose
# correction, zero before training, reaches the steering only (network.pedals_from_frame:
# gas and brake stay the frame's own); trained on the same demonstrations in 32 sequences of
# 4 steps per batch with history dropout 0.5, driven over a 4-frame window, its checkpoint
# chosen by driving. Two commands, the single frame, then the memory on it:
#   make train ARGS="experiment=bend_stops train.checkpoint=driving"
#   make train ARGS="experiment=memory train.frame_from=<that run's directory>"
defaults:
  - override /network: gru_residual
data:
  noise:            # experiment=bend_stops's demonstrations
    stop_every: 35
    stop_min_steer: 0.3
network:
  window: 4
  pedals_from_frame: true
train:
  batch_size: 128
  sequence_length: 4
  history_dropout: 0.5
  checkpoint: driving
task_name: memory
