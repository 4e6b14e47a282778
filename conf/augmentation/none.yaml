# No augmentation.
materialise: []         # copies added to the training rows: mirror
random: []              # drawn at sample time: colour, shift, noise
options:
  colour: {brightness: 0.1, contrast: 0.2}
  shift: {pixels: 4}
  noise: {std: 0.02}
