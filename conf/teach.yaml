# `make teach` / `python -m carbc.teach`: drive CarRacing-v3 yourself in gymnasium's
# window and record the runs you keep into a human store at ${paths.demos_dir}/${name}
# (appended to if it exists, over as many sessions as you like).
# Keys: LEFT / RIGHT steer -1 / +1, UP gas 0.5, DOWN brake 0.8 (all held),
# TAB save the run (and start a new track), SPACE new track (discard the run), ESC quit.
defaults:
  - env: default
  - paths: default
  - hydra: default
  - _self_

name: human             # store name under paths.demos_dir
store: ${paths.demos_dir}/${name}
export_folder: null     # also (re)write every saved run in the course folder format here
seed: null              # first track's seed, then +1 per new track; null = random in [1e9, 2^31)
max_steps: 1000         # a run ends (waits for TAB / SPACE) after this many steps
fps: 50                 # steps per second (CarRacing's own rate is 50)
task_name: teach
