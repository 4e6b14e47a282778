defaults: [none]
materialise: [mirror]
random: [colour, shift, noise]
