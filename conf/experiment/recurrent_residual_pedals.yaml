# @package _global_
# experiment=recurrent_residual with the pedals left to the single frame
# (network.pedals_from_frame=true): the memory corrects the steering's score only, and gas
# and brake are the trained single frame's, unchanged; the correction of every score had
# lowered the gas and lost time in every lap (issue 15; experiments/README.md, session 24).
#   make train ARGS="experiment=recurrent_residual_pedals train.frame_from=<a bend_stops run>"
defaults:
  - recurrent_residual
network:
  pedals_from_frame: true
task_name: recurrent_residual_pedals
