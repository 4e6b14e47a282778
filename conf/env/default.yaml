# CarRacing-v3 through TorchRL: SensorStrip -> ToTensorImage -> GrayScale? -> ScoreMask?
# -> CatFrames? -> StepCounter, RewardSum. Built by carbc.envs.make_env.
id: CarRacing-v3
color: gray          # rgb | gray
mask_score: true     # zero the score digits (rows 84-95, cols 0-11)
frame_stack: 1       # N frames stacked on the channel axis; 1 = off
max_steps: 1000      # StepCounter truncation (gymnasium's own limit is also 1000)
