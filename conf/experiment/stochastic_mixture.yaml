# @package _global_
# The mixture head's recipe on the stochastic expert's demonstrations (experiment=stochastic_demos,
# issue 15): checkpoint.pt keeps the last validation's weights (the steering likelihood's
# validation loss bottomed out at step 1000 of 3000, on weights that drove 356.8 on
# validation-50), decoded by the mixture's mean; measured in experiments/README.md.
#   make train ARGS=experiment=stochastic_mixture
defaults:
  - stochastic_demos
  - override /head: mixture
train:
  checkpoint: last
head:
  decode: mean
task_name: stochastic_mixture
