# `python -m carbc.evaluate`: score a driver on a protocol (seed list x step count).
defaults:
  - env: default
  - expert: default
  - protocol: leaderboard
  - paths: default
  - hydra: default
  - _self_

policy: expert     # expert (the scripted expert, conf/expert/) | run (a trained policy: run_dir=...)
run_dir: null
workers: 2         # episode worker processes; scores do not depend on it
task_name: evaluate
