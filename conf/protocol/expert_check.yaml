# The expert's quality check: 20 seeds disjoint from the course, demonstration and
# validation seeds, 1000 steps (a full lap fits).
name: expert_check
seeds: null
first_seed: 300000
count: 20
max_steps: 1000
