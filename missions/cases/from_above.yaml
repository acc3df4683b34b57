# Hard case: from above. An obstacle descends vertically onto the route (falling object,
# descending drone), drifting slightly against the direction of flight.
# Straight route at 5 m/s: its centre reaches the route point (50, 0, 10) at t = 10 s,
# when the vehicle does (from rest the vehicle is 0.5 s late and passes ~1.2 m from the
# centre, inside radius + body = 2.8 m).
name: case-from-above
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [100, 0, 10]
obstacles:
  - {id: descender, position: [55, 0, 40], velocity: [-0.5, 0, -3], radius: 2.5}
