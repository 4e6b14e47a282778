# Cross-entropy over finer classes: nine steering angles (the expert's range is
# [-0.4, 0.4]) times three pedal states; each demonstrated action's class is the nearest
# class action, and driving takes the probability-weighted mean of the class actions.
defaults: [classification]
classes: null
grid:
  steer: [-0.4, -0.25, -0.12, -0.04, 0.0, 0.04, 0.12, 0.25, 0.4]
  pedals:
    gas: [1.0, 0.0]
    coast: [0.0, 0.0]
    brake: [0.0, 0.8]
assign: nearest
decode: expectation
