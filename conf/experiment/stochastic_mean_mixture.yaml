# @package _global_
# experiment=stochastic_bend_mixture with the mixture's mean trained directly: beside the
# steering's negative log-likelihood, 500 x the squared error of the mixture's mean (the
# weighted mean of its components' means, what decode=mean drives; 500 as the pedals'
# weight, so steering and pedals keep regression's 1 : 1). Issue 15's floor, the mixture >=
# regression (experiment=stochastic_bend_stops) on the stochastic expert's demonstrations;
# chosen on 50 validation seeds x 1000 steps, measured in experiments/README.md (session 22).
#   make train ARGS=experiment=stochastic_mean_mixture
defaults:
  - stochastic_bend_mixture
head:
  mean_weight: 500
task_name: stochastic_mean_mixture
