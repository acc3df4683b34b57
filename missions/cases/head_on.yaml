# Hard case: head-on. An obstacle flies straight down the route towards the vehicle, so
# the relative velocity lies exactly on the collision-cone axis (beta = 0): the
# minimum-deflection plane is undefined and the planner must break the tie.
# Straight route at 5 m/s: the two meet dead centre at t = 10 s at (50, 0, 10)
# (t ~ 10.3 s near (49, 0, 10) when the vehicle starts from rest at 5 m/s^2).
name: case-head-on
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [100, 0, 10]
obstacles:
  - {id: head-on, position: [80, 0, 10], velocity: [-3, 0, 0], radius: 2.0}
