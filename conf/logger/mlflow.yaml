# TorchRL's MLflow logger (pip install -e '.[mlflow]'): tracking_uri=null keeps a SQLite
# store in <run dir>/metrics/mlflow.db (MLflow 3.10+ refuses a plain file store);
# `mlflow ui --backend-store-uri sqlite:///<run dir>/metrics/mlflow.db` shows it. Give a
# server's URI (http://...) to log there instead.
_target_: torchrl.record.loggers.MLFlowLogger
exp_name: carbc
tracking_uri: null
