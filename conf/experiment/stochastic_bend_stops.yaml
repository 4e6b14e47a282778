# @package _global_
# Regression on multi-modal demonstrations that stop in bends: the stochastic expert
# (experiment=stochastic_demos) with DART's steering noise on top (0.1, correlation 0.9)
# and experiment=bend_stops's forced stops; the baseline of the mixture's floor (issue 15,
# experiment=stochastic_bend_mixture), measured in experiments/README.md (session 19).
#   make train ARGS=experiment=stochastic_bend_stops
defaults:
  - stochastic_demos
  - bend_stops
data:
  noise:
    steer: 0.1
    correlation: 0.9
task_name: stochastic_bend_stops
