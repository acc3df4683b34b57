# Fleet: two streams of three vehicles each, in trail 4 m apart, cross at right angles
# over the origin at 4 m/s; the leaders reach the crossing together, then each follower
# meets the other stream's follower there. A static sphere stands 8.5 m south-east of
# the crossing, on the side the right-hand rule sends the eastbound stream to.
name: fleet-crossing-streams
frame: local_enu
vehicles:
  - {id: east-1, vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0},
     route: [[-20, 0, 10], [20, 0, 10]]}
  - {id: east-2, vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0},
     route: [[-24, 0, 10], [16, 0, 10]]}
  - {id: east-3, vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0},
     route: [[-28, 0, 10], [12, 0, 10]]}
  - {id: north-1, vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0},
     route: [[0, -20, 10], [0, 20, 10]]}
  - {id: north-2, vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0},
     route: [[0, -24, 10], [0, 16, 10]]}
  - {id: north-3, vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0},
     route: [[0, -28, 10], [0, 12, 10]]}
obstacles:
  - {id: pillar, position: [6, -6, 10], radius: 1.0}
