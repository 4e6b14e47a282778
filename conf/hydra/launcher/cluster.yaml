# Run a sweep's jobs on a SLURM cluster (hydra-submitit-launcher): one job per SLURM
# task, the same configs and run directories as on this machine.
#   python -m carbc.train -m hydra/launcher=cluster hydra.launcher.partition=gpu \
#       hydra.launcher.timeout_min=120 hydra.launcher.gpus_per_node=1 head=...,...
# partition: the SLURM partition (-p); timeout_min: wall-clock limit per job (-t);
# gpus_per_node / cpus_per_task / mem_gb: resources per job; array_parallelism: at most
# this many jobs at once. Logs go to <sweep dir>/.submitit/<job id>/.
defaults:
  - submitit_slurm
partition: null
timeout_min: 60
cpus_per_task: 2
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 16
nodes: 1
array_parallelism: 32
