# A simulated person at the keyboard (carbc.sim.person.SimulatedPerson): the scripted
# expert's judgement at a person's own speed, through a person's eyes and hands. This one
# is an average driver; person_clumsy and person_skilled are the others. Their scores on
# the validation protocol are in experiments/README.md.
#   make teach ARGS="teacher=person expert=person window=false runs=10 seed=1000000000 name=person"
defaults:
  - default
  - _self_
max_speed: 60           # its speed on straights (the expert's: 110)
person:
  reaction_delay: 4     # steps between a scene and the keys it calls for
  min_hold: 3           # a key, once pressed or released, stays so at least this many steps
  lapse_every: 400      # a lapse of attention on average this many steps apart ...
  lapse_steps: 25       # ... for this many steps: the keys stay as they were
  steer_key: 1.0        # the keyboard's keys: LEFT / RIGHT -1 / +1, UP gas 0.5, DOWN brake 0.8
  gas_key: 0.5
  brake_key: 0.8
  seed: 0               # its lapses' random stream, with the track
