# Learning from a person's runs is judged here: 50 validation seeds x 1000 steps (a
# full lap fits), and the same episodes' first 600 steps (the leaderboard's length).
# The persons' own scores and their learners' are in experiments/README.md.
name: validation_person
seeds: null
first_seed: ${seeds.validation.first}
count: 50
max_steps: 1000
also_at: [600]
