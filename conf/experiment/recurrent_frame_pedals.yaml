# @package _global_
# experiment=recurrent_bend_stops with the pedals read off the current frame
# (network.pedals_from_frame): the GRU's memory steers, and gas and brake come from the
# current frame's features alone, as the single frame's do; the GRU that remembered its
# approach braked harder into bends and lost time (issue 15); measured in
# experiments/README.md (session 19).
#   make train ARGS=experiment=recurrent_frame_pedals
defaults:
  - recurrent_bend_stops
network:
  pedals_from_frame: true
task_name: recurrent_frame_pedals
