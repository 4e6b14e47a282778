# @package _global_
# experiment=stochastic_mixture (the mixture over the steering, its last weights, decoded
# by the mixture's mean) on experiment=stochastic_bend_stops's demonstrations (issue 15's
# floor: the mixture >= regression on the stochastic expert's demonstrations); measured
# in experiments/README.md (session 19).
#   make train ARGS=experiment=stochastic_bend_mixture
defaults:
  - stochastic_mixture
  - bend_stops
data:
  noise:
    steer: 0.1
    correlation: 0.9
task_name: stochastic_bend_mixture
