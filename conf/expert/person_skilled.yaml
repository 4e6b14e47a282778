# A skilled simulated person (carbc.sim.person.SimulatedPerson): faster, quicker to react,
# lighter on the keys, seldom distracted. See person.yaml.
defaults:
  - person
  - _self_
max_speed: 75
person:
  reaction_delay: 3
  min_hold: 2
  lapse_every: 600
  lapse_steps: 20
  seed: 2
