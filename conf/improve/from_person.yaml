# Self-imitation for a person's learner (`experiment=from_person`): it leaves the road where the
# person did and at the person's speed, so each round branches off its own drive shortly before
# each stall with steering and speed noise (the way past is most often a touch of brake), and
# trains the branches that got past beside its own steady driving (the anchor), so that what the
# branches teach changes the policy there and not on the rest of the road.
#   make improve RUN=<a from_person run> ARGS=improve=from_person
# Measured on each simulated person's learner in experiments/README.md.
defaults:
  - self_imitation
  - _self_

tries: 3
noise:
  steer: 0.1
  pedal: 0.15
  press_on: false
branch: {lead: 40, length: 200, stalls: 2, slow: 0.5}
anchor: {weight: 1.0, slow: 0.5, lead: 1}
