# @package _global_
# The default recipe on demonstrations that also show standing still mid-track: while
# recording, forced stops (data.noise.stop_every, carbc/sim/expert.py: ForcedStops) brake
# the car to a standstill about every 400 steps, the labels staying the expert's, so a
# policy that stalls has seen the expert drive off again (issue 15); measured in experiments/README.md.
#   make train ARGS=experiment=stops
data:
  noise:
    stop_every: 400
task_name: stops
