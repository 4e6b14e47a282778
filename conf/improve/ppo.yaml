# Online fine-tuning with TorchRL's own parts (carbc.improvement.ppo): its collectors
# over the env, ClipPPOLoss on GAE advantages with a value network learnt from scratch,
# and a cloning term on the run's own demonstrations that keeps the policy near its
# teacher early on (DAPG). Regression heads (a Gaussian around the policy's action).
method: ppo
rounds: 3               # rounds of frames_per_round env steps, each ending in a score on the protocol
first_seed: ${seeds.improve.first}  # the collectors' seed (TorchRL's set_seed: its own episode stream)
collector: multi_sync   # multi_sync: TorchRL's MultiSyncCollector over `workers` processes | ray: its RayCollector (a Ray cluster)
envs_per_worker: 8      # envs each collector process steps together (one policy call for all; make bench: 1 -> 0.75, 4 -> 0.84, 8 -> 0.92)
frames_per_round: 24000 # env steps of each round
frames_per_batch: 2000  # env steps per collected batch (one PPO update each)
epochs: 4               # passes over each batch
minibatch: 250          # frames per gradient step
lr: 3.0e-5              # 1e-4 with 2-4 critic-only batches drove below the parent (experiments/README.md)
clip_epsilon: 0.1
gamma: 0.99
lmbda: 0.95
entropy_coeff: 0.0
critic_coeff: 0.5
init_std: 0.1           # the Gaussian's standard deviation over the unsquashed action, to start (then learnt)
critic_warmup: 8        # the first batches train the value network alone (16,000 env steps: its advantages mean something)
bc_coeff: 0.3           # the cloning term's weight: bc_coeff x bc_decay^k at batch k
bc_decay: 0.9
reward_scale: 0.1       # rewards x this for the value targets (episode returns are reported unscaled)
max_grad_norm: 0.5
final: best             # the run's checkpoint.pt: best (the round scored highest on protocol) | last
budget_steps: 400000    # env steps at most, all rounds together (fine-tuning and validation episodes)
