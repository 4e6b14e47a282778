# @package _global_
# Offline cloning from DART demonstrations (Laskey et al. 2017): while recording, the
# executed steering carries slowly drifting Gaussian noise and every stored label is the
# expert's clean action for the state it is in, so the demonstrations show the states a
# slightly wrong learner drifts into and how the expert comes back. No expert query
# after recording.
#   make train ARGS="experiment=dart"          (data.episodes=..., data.noise.steer=... to vary)
data:
  noise:
    steer: 0.1
    correlation: 0.9
  name: expert-dart${data.noise.steer}-rho${data.noise.correlation}-${data.episodes}x${data.max_steps}-seed${data.first_seed}
task_name: dart
