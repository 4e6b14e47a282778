# @package _global_
# A smoke run in about a minute: 2 short episodes, a few steps, 2 seeds x 30 steps; it checks
# that the whole pipeline runs, its score means nothing.
#   make train ARGS=experiment=fast_dev_run
data:
  episodes: 2
  max_steps: 60
  val_episodes: 1
train:
  steps: 20
  eval_every: 10
  log_every: 5
  batch_size: 16
protocol:
  name: fast_dev_run
  seeds: null
  first_seed: ${seeds.validation.first}  # 2 validation seeds
  count: 2
  max_steps: 30
task_name: fast_dev_run
