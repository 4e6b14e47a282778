# Reward-filtered self-imitation (expert iteration): each round the policy drives its
# own training seeds twice, once as it is and once with slow noise on its steering and
# speed; the stretches of road the noisy drive covered in fewer frames than the policy's
# own drive are added to the training data, and the policy fine-tunes on them beside
# its demonstrations.
method: self_imitation
rounds: 2               # rounds of exploring, filtering and fine-tuning (measured: 2; more: improve.rounds=N)
episodes: 12            # exploring episodes per round (each beside a noise-free drive of the same seed)
tries: 1                # exploring drives of each episode's track, each with its own noise, each judged against the one noise-free drive
max_steps: 1000         # steps per episode at most
first_seed: ${seeds.improve.first}  # round i, episode k: first_seed + (i - 1) x episodes + k (conf/seeds.yaml)
noise:                  # on the executed action (carbc.improvement.exploration.ExplorationNoise)
  steer: 0.0            # steering noise's standard deviation
  pedal: 0.15           # speed noise's: + more gas and less brake, - the other way
  correlation: 0.9      # of successive values: slow drifts
  press_on: true        # the speed noise only presses on (|noise|): holding back never beat the policy
  pulse: null           # the noise in pulses of this many steps (null: all the way), each after `pause` noise-free
  pause: 0              #   steps: only a pulse's windows are kept, judged with the policy's own drive after it
branch: null            # exploring drives from each track's first step; or branch off the noise-free drive before it stalls:
#   {lead: 40, length: 200, stalls: 2, slow: 0.5}: the noise starts `lead` steps before each of the drive's
#   first `stalls` stalls (50-step windows earning below `slow` x its mean window's tiles: off the road,
#   spun, stopped), `tries` branches each, each `length` steps long (carbc.improvement.segments.stalls)
anchor: null            # or {weight: 1.0, slow: 0.5, lead: 1}: the noise-free drives' steady stretches (their windows
#   earning >= `slow` x the drive's mean window's tiles, and the `lead` windows after each too) train as driven, each
#   frame of `weight`, so the kept windows change the policy where it went wrong and not elsewhere
#   (carbc.improvement.segments.steady_windows; the round's own drives only)
segment: 50             # window of steps judged at a time (carbc.improvement.segments)
margin: 0.03            # a window is kept when the policy's own drive needed >= 1 / (1 - margin) x its frames for that road
horizon: 50             # ... and for the window plus the steps after it (a fast entry that ends on the grass is dropped)
segment_weight: 8.0     # each kept frame's weight in the loss beside the demonstrations' 1 (data.own_weight; 1 fell below the parent)
steps_per_round: 1000   # fine-tuning steps of each round, from the previous round's weights
lr: 3.0e-4              # the fine-tuning's learning rate (null: the parent run's optimizer.lr)
interpolate: 1.0        # each round keeps this share of its fine-tuning's change from the previous round's weights (train.interpolate)
final: best             # the run's checkpoint.pt: best (the round scored highest on protocol) | last
budget_steps: 600000    # env steps at most, all rounds together (exploring, noise-free and validation episodes)
