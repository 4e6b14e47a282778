# Cross-entropy over action classes (default: the course's keyboard set).
_target_: carbc.learning.codecs.ClassCodec
classes:
  left: [-1.0, 0.0, 0.0]
  left_gas: [-1.0, 0.5, 0.0]
  right: [1.0, 0.0, 0.0]
  right_gas: [1.0, 0.5, 0.0]
  left_brake: [-1.0, 0.0, 0.8]
  right_brake: [1.0, 0.0, 0.8]
  gas: [0.0, 0.5, 0.0]
  brake: [0.0, 0.0, 0.8]
  none: [0.0, 0.0, 0.0]
steer_threshold: 0.1   # |steer| >= this counts as left/right
gas_threshold: 0.05
brake_threshold: 0.05
decode: argmax         # argmax | expectation (probability-weighted class actions)
assign: flags          # a demonstration's class: flags (left / right / gas / brake, as a keyboard sees it) | nearest (the nearest class action)
grid: null             # instead of classes: {steer: [angles], pedals: {name: [gas, brake]}} (head=classification_fine)
