defaults: [none]
random: [noise]
