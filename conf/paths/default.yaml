# Where things go. Everything under experiments/ except its README is git-ignored.
root_dir: ${oc.env:CARBC_ROOT,${carbc_cwd:}}   # CARBC_ROOT, else the working directory
experiments_dir: ${paths.root_dir}/experiments
demos_dir: ${paths.experiments_dir}/demos
expert_cache: ${paths.experiments_dir}/expert_scores   # expert scores per protocol (carbc.evaluate)
score_cache: ${paths.experiments_dir}/run_scores   # a checkpoint's scores per protocol (carbc.evaluate, make improve's round 0)
