# @package _global_
# experiment=recurrent_frame_pedals with history dropout (train.history_dropout=0.5; cf. the
# past-motion dropout of ChauffeurNet, Bansal et al. 2018): each training step also starts
# the GRU's memory from zero with probability 0.5, so the net learns to drive from short
# histories too and leans less on a memory of the dashboard's past actions (issue 15);
# measured in experiments/README.md (session 20).
#   make train ARGS=experiment=recurrent_history_dropout
defaults:
  - recurrent_frame_pedals
train:
  history_dropout: 0.5
task_name: recurrent_history_dropout
