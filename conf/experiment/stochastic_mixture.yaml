# @package _global_
# The mixture head on multi-modal demonstrations: the stochastic expert (two styles, left /
# right of the racing line, re-chosen every 100 steps, steering noise) with DART's steering
# noise on top and experiment=bend_stops's forced stops; a Gaussian mixture over the
# steering, its mean trained by MSE beside the likelihood (head.mean_weight: 500, the pedals'
# weight, so steering and pedals keep regression's 1 : 1), its last weights kept and
# decoded by the mixture's mean. Its baseline is experiment=stochastic_regression (the same
# demonstrations, the regression head); the two tie over four training seeds
# (experiments/README.md).
#   make train ARGS=experiment=stochastic_mixture
defaults:
  - override /expert: stochastic
  - override /head: mixture
data:
  noise:            # DART's steering noise on top of the expert's own, and the bend stops
    steer: 0.1
    correlation: 0.9
    stop_every: 35
    stop_min_steer: 0.3
  name: expert-stochastic${carbc_dart_tag:${data.noise},expert}-${data.episodes}x${data.max_steps}-seed${data.first_seed}
train:
  checkpoint: last
head:
  decode: mean
  mean_weight: 500
task_name: stochastic_mixture
