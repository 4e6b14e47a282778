# @package _global_
# DAgger as measured (experiments/README.md: 927.0 on the benchmark, 0.998 x the expert):
# round 0 = the default `make train` policy of its time (small net, regression head, mirror
# copies, 20 clean expert episodes), then 4 rounds of 8 mixture episodes x <= 1000 steps
# with beta = 0.5 * 0.5^(i-1), each round fine-tuned for 1500 steps from the last. Chosen
# before any run, not tuned on any score.
#   python -m carbc.dagger experiment=dagger
defaults:
  - override /network: small
  - override /head: regression
  - override /augmentation: mirror
data:
  noise:            # clean demonstrations, as when the recipe was measured
    steer: 0.0
    correlation: 0.0
dagger:
  rounds: 4
  episodes: 8
  max_steps: 1000
  first_seed: ${seeds.dagger.first}
  beta:
    kind: exponential
    start: 0.5
    decay: 0.5
  fine_tune: true
  steps_per_round: 1500
task_name: dagger
