# The default: strided convolutions that shrink the frame early (8x8 stride 4, as the
# Atari DQN does, then 4x4 and 3x3 stride 2), batch norm after each, and a small head
# (one 128-unit layer on 32 x 7 x 7 features). Against `small` it trained 3000 steps in
# 172 s against about 1,050 s, and its forward costs 0.098 of an env step (`small`: 0.148;
# experiments/LOG.md, 2026-12-16).
_target_: carbc.learning.networks.ConvPolicyNet
channels: [16, 32, 32]
kernels: [8, 4, 3]
strides: [4, 2, 2]
hidden: [128]
batch_norm: true
dropout: 0.0
use_sensors: false
channels_last: false     # true: the conv stack in the channels-last memory layout (faster for network=small)
