# The GRU policy (conf/network/gru.yaml) on the default `fast` encoder: 8x8 stride 4,
# 4x4 and 3x3 stride 2 convolutions with batch norm, a 128-unit layer, then the GRU.
defaults: [gru]
channels: [16, 32, 32]
kernels: [8, 4, 3]
strides: [4, 2, 2]
hidden: [128]
batch_norm: true
