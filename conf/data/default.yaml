# Which demonstrations to train on. store=null: the expert store named by the fields
# below, collected by `carbc.collect` first if it does not exist yet (and reused when
# it exists with the same expert config).
store: null
episodes: 20
first_seed: ${seeds.demonstrations.first}  # demo seeds first_seed + i (conf/seeds.yaml: disjoint from every other range)
max_steps: 1000
# the store under paths.demos_dir, e.g. expert-dart0.1-rho0.9-20x1000-seed100000 (clean: expert-20x1000-seed100000)
name: expert${carbc_dart_tag:${data.noise},expert}-${data.episodes}x${data.max_steps}-seed${data.first_seed}
noise:                  # DART: noise on the executed steering while recording; labels stay the expert's clean actions
  steer: 0.1            # its standard deviation (0: none, clean demonstrations)
  correlation: 0.9      # of successive values: slow drifts that the expert corrects (experiments/LOG.md, 2026-12-16)
  stop_every: 0         # forced stops: on average this many steps apart, the executed action brakes to a standstill (0: none)
  stop_steps: 30        # each stop's steps of braking (gas 0, brake 0.8): the car stops and stands; the expert then drives off
  stop_min_steer: 0     # a stop starts only where the steering is at least this (0: anywhere; 0.3: in bends)
  pedal_delay: 0        # delayed pedals: the executed gas and brake are the expert's, this many steps late (0: on time)
keys:                   # a person's keyboard runs (make teach, a course folder): the labels its keys call for
  lag: 0                # frame t trains on the keys of t + lag (auto: the lag estimated from the runs)
  smooth: 1             # the keys' mean over this many steps around each frame: their duty cycle (1: the keys)
  drift: 0              # zero weight for this many steps before each time the car leaves the road (0: none)
extra_stores: []        # more stores appended to the training set, e.g. human runs (make teach)
extra_weight: 1.0       # each frame of the extra stores weighs this much in the loss
own_stores: []          # the policy's own driving (make improve's kept segments): always trained on, labels as driven (keys: not applied)
own_weight: 1.0         # each frame of the own stores weighs this much in the loss
val_episodes: 2         # the last episodes (of all stores) validate: split by episode, never by frame...
val_from: all           # all: the last val_episodes of all stores together | store: of data.store only (extra stores all train)
val_tail: 0.1           # ...unless the stores hold too few: then the last 10 % of each run validates
balance: none           # none | class_weights | sampler  (classification / multilabel heads)
image_cache: false      # true: every training row's image built once, in RAM (faster sampling; 4 B per value per row)
