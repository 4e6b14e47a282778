# @package _global_
# The default before issue 15: clean expert demonstrations (no DART noise) and the
# exercise's small net (3 convs + a 4608 x 256 layer). Kept to reproduce that row of
# experiments/README.md (leaderboard 634.95, validation-50 0.744 x the expert).
#   make train ARGS="experiment=clean_small"
defaults:
  - override /network: small
data:
  noise:
    steer: 0.0
    correlation: 0.0
task_name: clean_small
