# The course leaderboard: these 10 seeds, 600 steps, sum of rewards (an episode that
# terminates early keeps its sum), mean of the 10 is the score. Never tune on them.
name: leaderboard
seeds: [22597174, 68545857, 75568192, 91140053, 86018367, 49636746, 66759182, 91294619, 84274995, 31531469]
max_steps: 600
