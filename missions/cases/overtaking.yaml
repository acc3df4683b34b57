# Hard case: overtaking. A slower obstacle (2 m/s) flies ahead along the route; the
# 5 m/s vehicle catches up with it and must pass it.
# Straight route at 5 m/s: it catches the obstacle at t = 10 s at (50, 0, 10) (t ~ 10.8 s
# near (51.7, 0, 10) from rest), rear-ending it dead centre.
name: case-overtaking
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [100, 0, 10]
obstacles:
  - {id: slow-ahead, position: [30, 0, 10], velocity: [2, 0, 0], radius: 2.0}
