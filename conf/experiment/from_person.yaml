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
# - train.checkpoint=driving: the weights that drove best on the selection tracks, not those of
#   the lowest loss on the person's held-out frames, whose labels are too noisy to tell which
#   drive better (one person's lowest loss drove 527.8 on validation-50, its best driving 621.1;
#   for the two others both chose the same step). The selection drives take about 7 minutes.
# The figures for each simulated person (conf/expert/person*.yaml) are in experiments/README.md.
data:
  keys:
    lag: auto
    smooth: 9
    drift: 30
train:
  checkpoint: driving
task_name: from_person
