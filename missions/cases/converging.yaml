# Hard case: several obstacles converging. Five obstacles from the north, the south, above,
# below and the north-east-above all aim at the same route point (50, 0, 10), arriving
# between t = 9.8 s and t = 10.5 s; the vehicle gets there at t = 10 s (10.5 s from rest).
# Their cones cover much of the speed sphere: a multi-obstacle (>= 3) case where speed
# change or braking may be the only way out. Each one alone hits the straight route
# (tests/unit/test_mission_files.py checks every one of them).
# Starts are meeting point - velocity * arrival time.
name: case-converging
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [100, 0, 10]
obstacles:
  - {id: north, position: [50, 30, 10], velocity: [0, -3, 0], radius: 2.0}       # arrives 10.0 s
  - {id: south, position: [50, -30.6, 10], velocity: [0, 3, 0], radius: 2.0}     # arrives 10.2 s
  - {id: above, position: [50, 0, 41.5], velocity: [0, 0, -3], radius: 2.0}      # arrives 10.5 s
  - {id: below, position: [50, 0, -14.5], velocity: [0, 0, 2.5], radius: 2.0}    # arrives 9.8 s
  - {id: ne-above, position: [71, 15, 25], velocity: [-2.1, -1.5, -1.5], radius: 2.0}  # 10.0 s
