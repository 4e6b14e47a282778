# @package _global_
# Regression on multi-modal demonstrations that stop in bends, the baseline of
# experiment=stochastic_mixture: the stochastic expert (two styles, left / right of the
# racing line, re-chosen every 100 steps, steering noise) with DART's steering noise on top
# (0.1, correlation 0.9) and experiment=bend_stops's forced stops. checkpoint.pt keeps the
# last weights, as the mixture's recipe does: on these demonstrations the lowest validation
# loss (step 2000 of training seed 0) drove 831.5 on 50 validation seeds x 1000 steps, the
# step-3000 weights 920.7 (experiments/README.md).
#   make train ARGS=experiment=stochastic_regression
defaults:
  - override /expert: stochastic
data:
  noise:            # DART's steering noise on top of the expert's own, and the bend stops
    steer: 0.1
    correlation: 0.9
    stop_every: 35
    stop_min_steer: 0.3
  name: expert-stochastic${carbc_dart_tag:${data.noise},expert}-${data.episodes}x${data.max_steps}-seed${data.first_seed}
train:
  checkpoint: last
task_name: stochastic_regression
