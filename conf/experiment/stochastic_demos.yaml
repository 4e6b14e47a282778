# @package _global_
# Train on multi-modal demonstrations: the stochastic expert (two styles, left / right
# of the racing line, re-chosen every 100 steps, steering noise), 20 episodes of its own.
#   make train ARGS="experiment=stochastic_demos head=mixture"
defaults:
  - override /expert: stochastic
data:
  noise:            # the stochastic expert's own steering noise only, no DART noise on top
    steer: 0.0
    correlation: 0.0
  name: expert-stochastic${carbc_dart_tag:${data.noise},expert}-${data.episodes}x${data.max_steps}-seed${data.first_seed}
task_name: stochastic_demos
