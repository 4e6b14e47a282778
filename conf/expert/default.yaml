# Scripted expert knobs (carbc.sim.expert.ExpertConfig); units are the simulator's (m, m/s).
# Tuned on validation seeds 1000-1079, never on the course seeds.
lookahead_min: 6.0      # pure-pursuit look-ahead at standstill (m)
lookahead_gain: 0.18    # extra look-ahead per m/s of speed (s)
lookahead_max: 22.0
steer_gain: 1.0         # steering action per radian of wheel angle
steer_rate: 0.25        # max change of the steering action per step (smooth hands)
max_speed: 110.0        # target speed on straights
lateral_accel: 250.0    # allowed v^2 * curvature in curves
brake_decel: 90.0       # deceleration assumed when planning braking
horizon: 70.0           # how far ahead the speed planner looks (m)
speed_band: 3.0         # dead band around the target speed
gas: 1.0                # gas below target
brake: 0.8              # brake above target (>= 0.9 locks the wheels)
steer_gas_cut: 0.15     # no gas while |steer| exceeds this ...
steer_gas_cut_speed: 20.0  # ... above this speed (so it can start)
slip_gas_cut: 4.0       # traction control: no gas while the slip angle exceeds this (deg)
yaw_damping: 0.05       # wheel angle (rad) per rad/s of yaw rate beyond the path's
gas_grip_fraction: 0.6  # no gas while cornering uses more than this share of lateral_accel
line_margin: 2.5        # the racing line keeps this far from the road edge (m)
line_iterations: 300    # smoothing passes of the racing line (0 = drive the centre line)
