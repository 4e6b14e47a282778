# The held-out benchmark: 100 seeds of its own range (seeds.benchmark, conf/seeds.yaml:
# disjoint from the course seeds and from every other seed range carbc uses), 1000
# steps (a full lap fits). Report it; never tune on it.
name: benchmark
seeds: null
first_seed: ${seeds.benchmark.first}
count: 100
max_steps: 1000
