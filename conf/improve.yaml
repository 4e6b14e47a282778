# `make improve RUN=<run dir>` / `python -m carbc.improve run_dir=<run>`: a trained run
# improves itself with the env's reward, into a run directory of its own that rebuilds
# its policy alone. Its rounds fine-tune with the parent run's own training config
# (network, head, optimiser, data); the `improve` group says how (conf/improve/).
defaults:
  - seeds                 # every seed range (conf/seeds.yaml), as ${seeds.<use>}
  - improve: self_imitation
  - protocol: validation50  # each round's score, and improve.final=best's choice: validation seeds only
  - paths: default
  - hydra: default
  - _self_

run_dir: null           # the run to improve (a training run directory with checkpoint.pt)
workers: auto           # episode worker processes; results do not depend on it
resume: false           # continue this run directory (hydra.run.dir=<improve run dir>) after its last finished round
task_name: improve
