# @package _global_
# Optuna search (hydra-optuna-sweeper, TPE with a fixed seed) over learning rate,
# batch size, dropout, frame stack and augmentation, maximising the score the train
# entry point returns: the leaderboard-style score (sum of rewards per episode, mean
# over seeds) on *validation* seeds (protocol=validation10: 10 seeds x 600 steps, its
# own eval/validation10.json). Tuning on the 10 course seeds would overfit the
# course's evaluation; score the chosen config there afterwards.
#   python -m carbc.train -m hparams_search=optuna [hydra.sweeper.n_trials=...]
# Results: <sweep dir>/optimization_results.yaml (best params and value) + report.md.
defaults:
  - override /hydra/sweeper: optuna
  - override /protocol: validation10

task_name: hparams_search

hydra:
  mode: MULTIRUN
  sweeper:
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
    direction: maximize
    study_name: carbc
    storage: null
    n_trials: 20
    n_jobs: 1
    params:
      optimizer.lr: tag(log, interval(1e-4, 3e-3))
      train.batch_size: choice(32, 64, 128)
      network.dropout: interval(0.0, 0.5)
      env.frame_stack: choice(1, 2, 4)
      augmentation: choice(none, mirror, mirror_colour_shift)
