# The small conv stack with memory: per-frame features -> GRU -> scores. The GRU's
# hidden state is carried across an episode's steps (reset at its start); training
# samples sequences of train.sequence_length steps (e.g. network=gru train.batch_size=128: 8 sequences of 16 steps).
_target_: carbc.learning.networks.RecurrentPolicyNet
hidden_size: 128
num_layers: 1
embedding: 128          # per-frame features fed to the GRU
skip: false             # true: the scores also see the current frame's features (a skip past the GRU)
window: null            # N: drive with the state rebuilt each step over the last N frames, as training sees it
memory_dashboard: true  # false: the GRU sees the road only (dashboards zeroed); the current sensors join at the head
pedals_from_frame: false  # true: gas and brake from the current frame's features, the memory steers
channels: [16, 32, 32]
kernels: [5, 5, 3]
strides: [2, 2, 2]
hidden: [256]
batch_norm: false
dropout: 0.0
use_sensors: false
