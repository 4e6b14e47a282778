# The held-out benchmark: 100 seeds disjoint from the course seeds and from every
# seed list carbc uses (demonstrations 100000+, validation 1000+, expert check
# 300000+, bench 400000+, DAgger 600000+, checkpoint selection 800000+), 1000 steps
# (a full lap fits). Report it; never tune on it.
name: benchmark
seeds: null
first_seed: 500000
count: 100
max_steps: 1000
