# The cluster launcher's code path on this machine (submitit_local): each job runs in a
# submitit-managed subprocess, as on SLURM, with the same resources per job. Use it to
# check a sweep before submitting it with hydra/launcher=cluster.
defaults:
  - submitit_local
timeout_min: 60
cpus_per_task: 2
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 16
nodes: 1
