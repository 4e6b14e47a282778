# @package _global_
# experiment=recurrent_short (the windowed GRU over 4 frames) on experiment=bend_stops's
# demonstrations: the GRU has seen the expert drive off from a standstill in a bend
# (issue 15); measured in experiments/README.md (session 18).
#   make train ARGS=experiment=recurrent_bend_stops
defaults:
  - recurrent_short
  - bend_stops
task_name: recurrent_bend_stops
