# Mirrored copies plus colour jitter and small shifts at sample time.
defaults: [none]
materialise: [mirror]
random: [colour, shift]
