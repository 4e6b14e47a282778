# @package _global_
# Your run fine-tuned on its demonstrations plus the takeovers you recorded with
# `make correct` (HG-DAgger): start from the run's weights, train 1500 steps on data.store
# and the correction store together, validate on the demonstrations only (every takeover trains).
#   make correct RUN=<run dir>                       # drive, take over, TAB to save
#   make train ARGS="experiment=corrections train.init_from=<run dir>"
# Give the same network / head / data overrides the run was trained with.
data:
  extra_stores: ["${paths.demos_dir}/corrections"]
  val_from: store
train:
  steps: 1500
task_name: corrections
