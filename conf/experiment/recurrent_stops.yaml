# @package _global_
# experiment=recurrent_window on experiment=stops's demonstrations (forced stops about
# every 400 steps): the GRU, driven as it trains, has seen the expert drive off from a
# standstill mid-track (issue 15); measured in experiments/README.md.
#   make train ARGS=experiment=recurrent_stops
defaults:
  - recurrent_window
  - stops
task_name: recurrent_stops
