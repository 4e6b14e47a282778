# Mirrored copies of every demonstration frame (road flipped, steering negated).
defaults: [none]
materialise: [mirror]
