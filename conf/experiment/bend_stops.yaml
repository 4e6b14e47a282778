# @package _global_
# The default recipe on demonstrations that stop in bends, and the single frame that
# experiment=memory builds on: while recording, forced stops start only where the steering
# is at least 0.3 (data.noise.stop_min_steer; about every 35 such steps, 30 steps of braking
# each), so the car stands still in a bend with its wheels turned and the expert drives off
# from there, the state in which policies stalled for good (experiments/README.md).
#   make train ARGS=experiment=bend_stops
data:
  noise:
    stop_every: 35
    stop_min_steer: 0.3
task_name: bend_stops
