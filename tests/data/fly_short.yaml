# Short e2e mission for the fly-mission tests: take off to 4 m, fly 24 m east at 4 m/s
# while one obstacle crosses the route from the north. The straight route meets it: the
# obstacle's centre reaches (12, 0, 4) at t = 3 s, when a vehicle starting from rest at
# 4 m/s is about there too, so the planner must avoid it.
name: fly-short-crossing
frame: local_enu
vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 4]
  - [24, 0, 4]
obstacles:
  - {id: crosser, position: [12, 6, 4], velocity: [0, -2, 0], radius: 1.0}
perception:
  position_noise: 0.05
  rate: 20.0
