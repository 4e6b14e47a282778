# @package _global_
# Regression on multi-modal demonstrations that stop in bends: the stochastic expert
# (experiment=stochastic_demos) with DART's steering noise on top (0.1, correlation 0.9)
# and experiment=bend_stops's forced stops; the baseline of the mixture's floor (issue 15,
# experiment=stochastic_bend_mixture), measured in experiments/README.md (session 19).
# checkpoint.pt keeps the last weights, as the mixture's recipe does (session 21): on these
# demonstrations the lowest validation loss (step 2000 of training seed 0) drove 831.5 on
# 50 validation seeds x 1000 steps, the step-3000 weights 920.7.
#   make train ARGS=experiment=stochastic_bend_stops
defaults:
  - stochastic_demos
  - bend_stops
data:
  noise:
    steer: 0.1
    correlation: 0.9
train:
  checkpoint: last
task_name: stochastic_bend_stops
