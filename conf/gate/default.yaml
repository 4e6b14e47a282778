# The corridor of scripted takeovers (carbc.sim.takeover.Gate; teacher=expert in
# `make correct`, dagger.labels=takeover): the expert takes the wheel when the car's
# rear axle is more than `enter` m from its racing line or the car points more than
# `heading` rad off the line, and hands back after at least `min_steps` steps, once
# the car is within `leave` m and half the heading limit. The road is 13.3 m wide;
# the racing line keeps 2.5 m from its edges. Chosen before any run, not tuned.
enter: 2.0
leave: 0.75
heading: 0.6
min_steps: 10
