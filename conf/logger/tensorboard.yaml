# TorchRL's TensorBoard logger (pip install -e '.[tensorboard]'):
# tensorboard --logdir <run dir>/metrics
_target_: torchrl.record.loggers.TensorboardLogger
exp_name: metrics
