# @package _global_
# The default sweep (`make sweep`): the four heads x {no augmentation, mirror}, each job a
# complete default training run scored on the course leaderboard; the sweep directory
# ends with report.md / report.png comparing them.
#   make sweep                  # = python -m carbc.train -m experiment=heads_sweep
task_name: heads_sweep
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      head: classification,multilabel_fine,regression,mixture
      augmentation: none,mirror
