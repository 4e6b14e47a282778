# `python -m carbc.evaluate`: score a driver on `protocol` and `benchmark` (conf/protocol/).
defaults:
  - seeds                 # every seed range (conf/seeds.yaml), as ${seeds.<use>}
  - env: default
  - expert: default
  - protocol: leaderboard
  - protocol@benchmark: benchmark   # benchmark=null skips it; protocol@benchmark=<name> picks another
  - paths: default
  - hydra: default
  - _self_

policy: expert        # expert (the scripted expert, conf/expert/) | run (a trained policy: run_dir=...)
run_dir: null
workers: auto            # episode worker processes; scores do not depend on it
compare_expert: true  # score the expert on the same seeds (cached) and report policy ÷ expert
plots: true           # PNGs in <run>/plots/: learning curves, per-seed scores, actions (and confusion matrix)
video:
  episodes: [best, worst]   # of `protocol`: best | worst | a seed; [] for none
  format: mp4               # mp4 | gif
  fps: 50
  scale: 4                  # frame upscaling in the video
  expert_overlay: false     # also show the expert's action for the same frame
task_name: evaluate
