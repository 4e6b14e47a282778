# @package _global_
# A person's keyboard runs (a course folder imported by `make demos`, or a `make teach`
# store): train each frame on what the person meant, not on the keys as they fell.
#   make train ARGS="experiment=from_person data.store=<the store>"
# - data.keys.lag=auto: the keys come some steps after the scene that called for them;
#   the lag is estimated from the runs (carbc.learning.keys.estimate_lag) and frame t
#   trains on the keys of t + lag;
# - data.keys.smooth: the keys' mean over a short window, the steering their tapping
#   encodes, as a regression target;
# - data.keys.drift: the steps that led the car off the road (a lapse, a mistake) train
#   nothing; the way back keeps its weight.
# The figures for each simulated person (conf/expert/person*.yaml) are in experiments/README.md.
data:
  keys:
    lag: auto
    smooth: 9
    drift: 30
task_name: from_person
