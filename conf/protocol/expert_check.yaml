# The expert's quality check: 20 seeds of its own range (seeds.expert_check,
# conf/seeds.yaml: disjoint from the course, demonstration and validation seeds), 1000
# steps (a full lap fits).
name: expert_check
seeds: null
first_seed: ${seeds.expert_check.first}
count: 20
max_steps: 1000
