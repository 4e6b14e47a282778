# CarRacing-v3 through TorchRL: SensorStrip -> FrameImage (ToTensorImage, gray?, score
# mask?) -> CatFrames?. Built by carbc.sim.env.make_env.
id: CarRacing-v3
color: gray          # rgb | gray
mask_score: true     # zero the score digits (rows 84-95, cols 0-11)
frame_stack: 1       # N frames stacked on the channel axis; 1 = off
mask_older_dashboards: false  # zero the dashboard strip (rows 84-95) of every stacked frame but the newest (copycat)
max_steps: 1000      # truncation (gymnasium's TimeLimit, max_episode_steps)
