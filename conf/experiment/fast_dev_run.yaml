# @package _global_
# A smoke run in about a minute: 2 short episodes, a few steps, 2 seeds x 30 steps.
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
  seeds: [1000, 1001]
  max_steps: 30
task_name: fast_dev_run
