# Quick e2e out-and-back (~9 s of mission time): take off to 2.5 m, fly 12 m east and back
# to the start. The goal is the start: the service must fly the whole route before it
# calls the mission done (and its summary lists when each waypoint was passed).
name: fly-e2e-out-and-back
frame: local_enu
vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 2.5]
  - [12, 0, 2.5]
  - [0, 0, 2.5]
