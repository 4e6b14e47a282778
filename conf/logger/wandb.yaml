# TorchRL's Weights & Biases logger (pip install -e '.[wandb]'): one W&B run per training
# run, its files under <run dir>/metrics/wandb/. offline=true (or WANDB_MODE=offline)
# logs without a network; `wandb sync <run dir>/metrics/wandb/offline-run-*` uploads later.
_target_: torchrl.record.loggers.WandbLogger
exp_name: metrics
project: carbc
offline: false
