# The Optuna search's protocol (hparams_search=optuna): 10 of the validation range
# (conf/seeds.yaml) x 600 steps, the leaderboard's episode length. Quick and noisy (a
# 10-seed mean has a standard error near 90 points): it ranks trials, validation50
# confirms a choice, and the course seeds score it last.
name: validation10
seeds: null
first_seed: ${seeds.validation.first}
count: 10
max_steps: 600
