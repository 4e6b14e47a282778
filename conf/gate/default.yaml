# The corridor of scripted takeovers (carbc.sim.takeover.Gate; teacher=expert in
# `make correct`, dagger.labels=takeover): the expert takes the wheel when the car's
# rear axle is more than `enter` m from its racing line or the car points more than
# `heading` rad off the line, and hands back after at least `min_steps` steps, once
# the car is within `leave` m and half the heading limit. The road is 13.3 m wide;
# the racing line keeps 2.5 m from its edges, and the expert itself cuts tight corners
# up to 6.6 m off it: driven by the expert, this gate still takes over 11.5 % of the
# steps (2.0 m: 21.6 %; seeds 1000-1005 x 600 steps). Chosen before any HG-DAgger run.
enter: 3.0
leave: 1.0
heading: 0.6
min_steps: 10
