# The tuning protocol (since 2026-12-16): 50 validation seeds x 600 steps (the leaderboard's
# episode length). A 10-seed mean has a standard error near 90 points; 50 seeds bring
# it near 40. Choose recipes on these, never on the course seeds.
name: validation50
seeds: null
first_seed: ${seeds.validation.first}
count: 50
max_steps: 600
