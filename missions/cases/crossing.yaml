# Hard case: crossing. An obstacle crosses the route at right angles from the north
# (+y), level with the vehicle.
# Straight route at 5 m/s: its centre reaches the route point (50, 0, 10) at t = 10 s,
# exactly when the vehicle does (starting from rest the vehicle is 0.5 s late and still
# passes ~1.3 m from the centre, inside radius + body = 2.8 m).
name: case-crossing
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [100, 0, 10]
obstacles:
  - {id: crosser, position: [50, 30, 10], velocity: [0, -3, 0], radius: 2.5}
