# Four sigmoid outputs left / right / gas / brake with BCE.
_target_: carbc.learning.codecs.MultiLabelCodec
steer_threshold: 0.1
gas_threshold: 0.05
brake_threshold: 0.05
thresholds: [0.5, 0.5, 0.5, 0.5]   # decision thresholds when driving
steer: 1.0                          # action values a set label stands for
gas: 0.5
brake: 0.8
decode: threshold                   # threshold | expectation (steer, gas scaled by probabilities)
targets: hard                       # hard (binary flags) | soft (fraction of each action value)
