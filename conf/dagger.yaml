# `make dagger` / `python -m carbc.dagger`: DAgger rounds on top of a training run's
# config (every group of train.yaml applies: network, head, optimizer, ...). The
# rounds' settings are the `dagger` group (conf/dagger/default.yaml), which sits
# before `experiment` so recipes such as experiment=dagger can set them.
defaults:
  - train
  - override dagger: default
  - override gate: default # the takeover corridor (dagger.labels=takeover only)
  - _self_
