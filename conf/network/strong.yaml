# A stronger net: more channels, batch norm, dropout, and the dashboard sensors fed
# into the fully connected layers.
_target_: carbc.learning.networks.ConvPolicyNet
channels: [32, 64, 64, 128]
kernels: [5, 3, 3, 3]
strides: [2, 2, 2, 2]
hidden: [512, 128]
batch_norm: true
dropout: 0.3
use_sensors: true
channels_last: false     # true: the conv stack in the channels-last memory layout (faster for network=small)
