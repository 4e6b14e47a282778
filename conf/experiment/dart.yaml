# @package _global_
# DART demonstrations (the default data since issue 15) on the exercise's small net: the
# row that showed DART's gain before the network changed (experiments/README.md).
# DART (Laskey et al. 2017): while recording, the executed steering carries slowly
# drifting Gaussian noise (data.noise) and every stored label is the expert's clean
# action for the state it is in, so the demonstrations show the states a slightly
# wrong learner drifts into and how the expert comes back. No expert query after recording.
#   make train ARGS="experiment=dart"
defaults:
  - override /network: small
task_name: dart
