defaults: [none]
random: [colour]
