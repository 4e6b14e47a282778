# Memory on a trained single frame (carbc.learning.networks.ResidualMemoryNet): the scores
# of the single-frame policy given by train.frame_from, plus a GRU's correction that is zero
# before training. The GRU reads the frame's last hidden layer; the frame's options below
# are the default `fast` network's and must be the given run's.
defaults: [fast]
_target_: carbc.learning.networks.ResidualMemoryNet
hidden_size: 128
num_layers: 1
window: null            # N: drive with the state rebuilt each step over the last N frames, as training sees it
frozen_frame: true      # false: the single frame's weights train too
pedals_from_frame: false  # true: the memory corrects the steering only; gas and brake stay the single frame's
