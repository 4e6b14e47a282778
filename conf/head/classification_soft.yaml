# Cross-entropy over the keyboard's nine classes, but driven like the expert: gentle
# steering (0.4) and full gas. Targets are the same as `classification` (the flag rule);
# only the actions the classes stand for differ.
defaults: [classification]
classes:
  left: [-0.4, 0.0, 0.0]
  left_gas: [-0.4, 1.0, 0.0]
  right: [0.4, 0.0, 0.0]
  right_gas: [0.4, 1.0, 0.0]
  left_brake: [-0.4, 0.0, 0.8]
  right_brake: [0.4, 0.0, 0.8]
  gas: [0.0, 1.0, 0.0]
  brake: [0.0, 0.0, 0.8]
  none: [0.0, 0.0, 0.0]
