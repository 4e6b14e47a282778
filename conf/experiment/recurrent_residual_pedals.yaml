# @package _global_
# experiment=recurrent_residual with the pedals left to the single frame
# (network.pedals_from_frame=true): the memory corrects the steering's score only, and gas
# and brake are the trained single frame's, unchanged. On the benchmark over training seeds
# 0, 1 and 3: 933.4, 932.4 and 932.5 against their single frames' 930.1, 932.0 and 932.7
# (issue 15's GRU >= 1 frame; experiments/README.md, session 24).
#   make train ARGS="experiment=bend_stops train.checkpoint=driving"
#   make train ARGS="experiment=recurrent_residual_pedals train.frame_from=<that run's directory>"
defaults:
  - recurrent_residual
network:
  pedals_from_frame: true
task_name: recurrent_residual_pedals
