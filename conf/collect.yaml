# `make demos` / `python -m carbc.collect`: record expert episodes, or import a
# course-format folder, into a demonstration store at ${paths.demos_dir}/${name}.
defaults:
  - seeds                 # every seed range (conf/seeds.yaml), as ${seeds.<use>}
  - env: default
  - expert: default
  - paths: default
  - hydra: default
  - _self_

source: expert          # expert | folder | minari
path: null              # source=folder: the folder of observation_%05d.npy / action_%05d.npy
dataset: null           # source=minari: a local Minari dataset id (in MINARI_DATASETS_PATH, default ~/.minari/datasets)
episodes: 20            # source=expert: number of episodes
first_seed: ${seeds.demonstrations.first}  # episode i has seed first_seed + i (conf/seeds.yaml: disjoint from every other range)
max_steps: 1000         # per episode (it also ends at lap completion or leaving the playfield)
noise:                  # source=expert, DART: noise on the executed steering while recording; labels stay the expert's clean actions
  steer: 0.1            # its standard deviation (0: none, clean demonstrations); the default is what `make train` records
  correlation: 0.9      # of successive values: slow drifts that the expert corrects
  stop_every: 0         # forced stops: on average this many steps apart, the executed action brakes to a standstill (0: none)
  stop_steps: 30        # each stop's steps of braking (gas 0, brake 0.8): the car stops and stands; the expert then drives off
  stop_min_steer: 0     # a stop starts only where the steering is at least this (0: anywhere; 0.3: in bends)
  pedal_delay: 0        # delayed pedals: the executed gas and brake are the expert's, this many steps late (0: on time)
workers: auto              # episode worker processes
name: ${source}${carbc_dart_tag:${noise},${source}}-${episodes}x${max_steps}-seed${first_seed}
task_name: collect
store: ${paths.demos_dir}/${name}
overwrite: false        # replace an existing store of the same name
export_folder: null     # also write the store in the course folder format here
export_minari: null     # also write the store as this local Minari dataset, e.g. carbc/expert-v0
