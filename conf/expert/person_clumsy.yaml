# A clumsy simulated person (carbc.sim.person.SimulatedPerson): slow, late, heavy-handed,
# often distracted. See person.yaml.
defaults:
  - person
  - _self_
max_speed: 50
person:
  reaction_delay: 6
  min_hold: 4
  lapse_every: 300
  lapse_steps: 30
  seed: 1
