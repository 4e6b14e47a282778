# Jobs in parallel on this machine (hydra-joblib-launcher, loky processes). On 2 cores
# run 2 jobs, each with one torch thread and one episode worker, or they fight over
# the cores: python -m carbc.train -m hydra/launcher=parallel train.threads=1 workers=1 ...
defaults:
  - joblib
n_jobs: 2
