defaults: [none]
random: [shift]
