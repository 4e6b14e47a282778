# The scripted expert with two driving styles (multi-modal demonstrations): the racing
# line shifted lane_offset metres left or right (inside vs outside line through
# curves), chosen at random per episode and again every style_steps steps, plus a
# little steering noise. Reproducible: style_seed and the track seed the choices.
defaults:
  - default
  - _self_
lane_offset: 1.5        # each style's line, left or right of the racing line (m)
style_steps: 100        # a new style choice every this many steps (0 = one per episode)
steer_noise: 0.05       # standard deviation of Gaussian steering noise
style_seed: 0
style: -1               # -1: drawn at random (as above); 0 / 1: always the left / right line
