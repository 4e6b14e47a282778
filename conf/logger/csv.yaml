# TorchRL's CSV logger: <run dir>/metrics/scalars/{train,val}/<name>.csv
_target_: torchrl.record.loggers.CSVLogger
exp_name: metrics
