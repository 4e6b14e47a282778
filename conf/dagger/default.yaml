# @package _global_
# DAgger's rounds (`python -m carbc.dagger` selects this; plain training leaves it out).
# A group in train.yaml's defaults before `experiment`, so experiment recipes can
# override these values (conf/experiment/dagger.yaml).
task_name: dagger
dagger:
  labels: expert           # expert: every visited state labelled (DAgger) | takeover: only the expert's takeovers
                           # outside conf/gate's corridor (HG-DAgger; beta is then unused)
  start_from: null         # a finished training run (scored on the same protocol) to take as round 0
  final: last              # the run's checkpoint.pt: the last round's, or best (the round scored highest on protocol)
  rounds: 4                # DAgger rounds after round 0 (plain cloning)
  episodes: 8              # mixture episodes per round
  max_steps: 1000          # steps per mixture episode at most
  first_seed: ${seeds.dagger.first}  # rollout seeds (conf/seeds.yaml: disjoint from every other range)
  beta:                    # probability that the expert drives a step, per round i = 1..R
    kind: exponential      # constant (start) | linear (start -> end) | exponential (start * decay^(i-1))
    start: 0.5
    end: 0.0
    decay: 0.5
  fine_tune: true          # start each round from the previous round's weights (else from scratch)
  steps_per_round: 1500    # optimizer steps of a fine-tuning round (from scratch: train.steps)
