# Quick e2e mission for the fly-mission tests (~8 s of mission time): take off to 2.5 m,
# fly 24 m east at up to 4 m/s. One obstacle crosses the route from the north: its centre
# reaches (12, 0, 2.5) at t = 3 s, about when a vehicle starting from rest gets there, so
# the straight route would hit it (the no-avoidance bspline follower does) and the planner
# has to avoid it.
name: fly-e2e-crossing
frame: local_enu
vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 2.5]
  - [24, 0, 2.5]
obstacles:
  - {id: crosser, position: [12, 6, 2.5], velocity: [0, -2, 0], radius: 1.0}
perception:
  position_noise: 0.05
  rate: 20.0
