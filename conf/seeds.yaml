# @package seeds
# Every seed range carbc uses, each written once (composed into every command's config
# as `seeds`). An episode "with seed s" is env.reset(seed=s). The ranges are disjoint
# (tests/test_seeds.py proves it on the composed configs), so no list is ever tuned,
# selected or trained on another's episodes. A range is {first, count}: seeds
# first .. first + count - 1, reserved whole for its use; the configs that use one
# refer to it by interpolation (first_seed: ${seeds.validation.first}) and code reads
# it with carbc.config.seeds.
course: [22597174, 68545857, 75568192, 91140053, 86018367, 49636746, 66759182, 91294619, 84274995, 31531469]  # the course leaderboard (protocol=leaderboard): scoring only, never tuned on or driven elsewhere
validation: {first: 1000, count: 1000}              # tuning: protocol=validation (20 x 1000 steps), validation50, validation10 (the Optuna search), the expert's knobs
demonstrations: {first: 100000, count: 100000}      # expert demonstrations (data.first_seed, collect's first_seed)
expert_check: {first: 300000, count: 100000}        # the expert's quality check (protocol=expert_check)
bench: {first: 400000, count: 100000}               # make bench's episodes
benchmark: {first: 500000, count: 100000}           # the held-out benchmark (protocol=benchmark: 100 seeds): report it, never tune on it
dagger: {first: 600000, count: 100000}              # DAgger's and HG-DAgger's rollouts (dagger.first_seed; round i, episode k: first + (i-1) x episodes + k)
tests: {first: 700000, count: 100000}               # the test suite's own episodes (tests/)
selection: {first: 800000, count: 100000}           # train.checkpoint=driving's checkpoint selection (train.selection)
improve: {first: 900000, count: 100000}             # make improve's own episodes (improve.first_seed; round i, episode k: first + (i-1) x episodes + k)
teach: {first: 1000000000, count: 1147483647}       # make teach / make correct with seed=null: a random first track in [1e9, 2^31 - 1)
