# Hard case: an obstacle faster than the vehicle. It comes from behind along the route at
# 10 m/s (the vehicle flies 5 m/s): the vehicle cannot outrun it and there is no real
# root for the speed-preserving deflection along every generatrix; it must side-step.
# Straight route at 5 m/s: the obstacle hits it from behind at t = 8 s at (40, 0, 10)
# (t ~ 7.5 s near (35, 0, 10) when the vehicle starts from rest).
# At t = 0 it is 40 m behind the start, outside the 15 m sensing range.
name: case-fast-obstacle
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [100, 0, 10]
obstacles:
  - {id: fast-behind, position: [-40, 0, 10], velocity: [10, 0, 0], radius: 2.0}
