# Which demonstrations to train on. store=null: the expert store named by the fields
# below, collected by `carbc.collect` first if it does not exist yet (and reused when
# it exists with the same expert config).
store: null
episodes: 20
first_seed: 100000      # demo seeds first_seed + i: disjoint from course, validation, check seeds
max_steps: 1000
name: expert-${data.episodes}x${data.max_steps}-seed${data.first_seed}  # the store under paths.demos_dir
noise:                  # DART: noise on the executed steering while recording; labels stay the expert's clean actions
  steer: 0.0            # its standard deviation (0: none)
  correlation: 0.0      # of successive values (e.g. 0.95: slow drifts that the expert corrects)
extra_stores: []        # more stores appended to the training set, e.g. human runs (make teach)
val_episodes: 2         # the last episodes (of all stores) validate: split by episode, never by frame
balance: none           # none | class_weights | sampler  (classification / multilabel heads)
image_cache: false      # true: every training row's image built once, in RAM (faster sampling; 4 B per value per row)
