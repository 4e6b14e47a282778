# Seeds for tuning (expert knobs, hyper-parameters): use these, never the course seeds.
# 20 of the validation range (conf/seeds.yaml) x 1000 steps (a full lap fits).
name: validation
seeds: null
first_seed: ${seeds.validation.first}
count: 20
max_steps: 1000
