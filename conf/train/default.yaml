# The optimisation loop.
steps: 3000             # gradient steps
batch_size: 64          # frames per batch (recurrent networks: batch_size / sequence_length sequences)
sequence_length: 16     # recurrent networks only: consecutive steps of one episode per sampled sequence
eval_every: 500         # validation loss / metrics every this many steps (and at the end)
history_dropout: 0.0    # recurrent networks: each training step also starts the memory from zero with this probability (history dropout, against copying the dashboard's past actions)
keyframe_weight: 0.0    # > 0: each frame's loss x (1 + this x its label's change from the previous step's / the mean change), mean 1 (against copycat policies)
ema_decay: 0.0          # > 0 (e.g. 0.999): validate and keep (checkpoint.pt) an exponential moving average of the weights
checkpoint: best        # what checkpoint.pt keeps: best (lowest validation loss) | last (the latest validation: for likelihood heads, whose loss can bottom out early) | driving (the highest mean score on train.selection's seeds, driven at every validation)
selection:              # train.checkpoint=driving only: the episodes each validation's weights drive (a protocol: seeds disjoint from every other list)
  name: selection
  seeds: null
  first_seed: ${seeds.selection.first}
  count: 10
  max_steps: 1000
log_every: 50
threads: 2              # torch intra-op threads
device: auto            # auto (cuda when torch sees a GPU) | cpu | cuda | cuda:<index>: batches, network, loss, optimiser
deterministic: false    # torch's deterministic algorithms (CUDA; CPU training is bit-reproducible anyway)
init_from: null         # a run directory or checkpoint.pt whose weights to start from (fine-tuning)
interpolate: 1.0        # with init_from: checkpoint.pt keeps this share of the fine-tuning's change, init + share x (tuned - init) (WiSE-FT); 1 = the tuned weights
frame_from: null        # network=gru_residual: the single-frame run (directory or checkpoint.pt) whose scores its memory corrects
scheduler:              # optional learning-rate schedule (null = constant)
  _target_: torch.optim.lr_scheduler.CosineAnnealingLR
  _partial_: true
  T_max: ${train.steps}
