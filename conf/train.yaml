# `make train` / `python -m carbc.train`: demonstrations -> buffer -> loss -> optimiser
# -> checkpoint -> course leaderboard score. Every choice below is a config group.
defaults:
  - _self_              # first: groups and experiment recipes override these values
  - seeds               # every seed range (conf/seeds.yaml), as ${seeds.<use>}
  - env: default
  - expert: default
  - data: default
  - network: fast
  - head: regression
  - optimizer: adam
  - augmentation: mirror
  - train: default
  - logger: csv
  - protocol: leaderboard
  - paths: default
  - hydra: default
  - dagger: null           # DAgger's rounds: python -m carbc.dagger picks dagger=default
  - gate: null             # HG-DAgger's corridor: python -m carbc.dagger picks gate=default
  - experiment: null
  - hparams_search: null   # hparams_search=optuna: an Optuna search (a multirun)

task_name: train        # run directories go to experiments/<task_name>/
seed: 0
workers: auto              # processes for collection and evaluation
resume: false           # continue this run directory (hydra.run.dir=<run dir>) from its last.pt
