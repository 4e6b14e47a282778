# The course leaderboard: its 10 seeds (seeds.course, conf/seeds.yaml), 600 steps, sum of
# rewards (an episode that terminates early keeps its sum), mean of the 10 is the score.
# Never tune on them.
name: leaderboard
seeds: ${seeds.course}
max_steps: 600
