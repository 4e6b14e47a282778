# Seeds for tuning (expert knobs, hyper-parameters): use these, never the course seeds.
name: validation
seeds: null
first_seed: 1000
count: 20
max_steps: 1000
