# `make teach` / `python -m carbc.teach`: drive CarRacing-v3 yourself in gymnasium's
# window and record the runs you keep into a human store at ${paths.demos_dir}/human.
# `make correct RUN=<run dir>` (mode=correct): the run's policy drives; hold any arrow
# key to take over, and only your takeovers are recorded, into ${paths.demos_dir}/corrections.
# Stores are appended to if they exist, over as many sessions as you like.
# Keys: LEFT / RIGHT steer -1 / +1, UP gas 0.5, DOWN brake 0.8 (all held),
# TAB save the run (and start a new track), SPACE new track (discard the run), ESC quit.
defaults:
  - seeds                 # every seed range (conf/seeds.yaml), as ${seeds.<use>}
  - env: default
  - expert: default      # teacher=expert or person (expert=person, person_clumsy, person_skilled)
  - gate: default        # teacher=expert only
  - paths: default
  - hydra: default
  - _self_

mode: record            # record: you drive, every step is kept | correct: run_dir's policy drives, takeovers are kept
run_dir: null           # mode=correct: the training run whose policy drives
teacher: human          # record: human (you) | person (a simulated person: expert=person, person_clumsy, person_skilled); correct: human | expert (scripted, outside conf/gate)
runs: null              # save every run when it ends and stop after this many (null: TAB / SPACE / ESC decide)
window: true            # false: no window, as fast as the CPU goes (teacher=person or expert only)
name: null              # store name under paths.demos_dir (null: human, person, or corrections in mode=correct)
store: null             # the store's path (null: ${paths.demos_dir}/<name>)
export_folder: null     # also (re)write every saved run in the course folder format here
seed: null              # first track's seed, then +1 per new track; null = random in [1e9, 2^31)
max_steps: 1000         # a run ends (waits for TAB / SPACE) after this many steps
fps: 50                 # steps per second (CarRacing's own rate is 50)
task_name: teach
