# @package _global_
# experiment=stack4 with the older frames' dashboards zeroed (carbc/sim/history.py), so
# that the net cannot read its previous actions off them; measured in experiments/README.md.
#   make train ARGS=experiment=stack4_masked
defaults:
  - stack4
env:
  mask_older_dashboards: true
task_name: stack4_masked
