# @package _global_
# HG-DAgger with scripted takeovers (experiments/README.md: round 1 drove 928.8 on the
# benchmark, 1.000 x the expert, after 1,918 takeover steps): round 0 = the policy
# experiment=dagger starts from (small net, regression head, mirror copies,
# 20 clean expert episodes), then 3 rounds of 8 episodes x <= 1000 steps in which the
# learner drives and the expert takes the wheel only outside conf/gate's corridor.
# Only the takeover steps are labelled (data/corrections/ in the run directory); each
# round fine-tunes the last round's weights for 1500 steps on the demonstrations plus
# every correction so far, and is scored on validation-50. Chosen before any run, but
# for `final: best` (the run's checkpoint is the round that drove best on validation-50).
#   python -m carbc.dagger experiment=hg_dagger
#   (dagger.start_from=<a run of network=small data.noise.steer=0 data.noise.correlation=0
#    scored on validation50> skips round 0's training)
defaults:
  - override /network: small
  - override /head: regression
  - override /augmentation: mirror
  - override /protocol: validation50
data:
  noise:            # clean demonstrations, as in experiment=dagger
    steer: 0.0
    correlation: 0.0
dagger:
  labels: takeover
  rounds: 3
  episodes: 8
  max_steps: 1000
  first_seed: ${seeds.dagger.first}
  fine_tune: true
  steps_per_round: 1500
  final: best       # keep the round that drove best on validation-50 (added after the measured run: see experiments/README.md)
task_name: hg_dagger
