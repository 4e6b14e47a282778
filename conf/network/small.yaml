# The exercise's small net: 3 conv layers + 2 hidden fully connected, LeakyReLU.
# in_channels and num_outputs are filled in from the env and head configs.
_target_: carbc.learning.networks.ConvPolicyNet
channels: [16, 32, 32]
kernels: [5, 5, 3]
strides: [2, 2, 2]
hidden: [256, 64]
batch_norm: false
dropout: 0.0
use_sensors: false
channels_last: true        # oneDNN runs this stack faster channels-last (experiments/LOG.md, 2026-12-21)
