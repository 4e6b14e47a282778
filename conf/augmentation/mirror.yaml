# A mirrored copy of every demonstration frame (road flipped, steering negated): one more
# training row each, whose image is mirrored when the row is sampled.
defaults: [none]
materialise: [mirror]
