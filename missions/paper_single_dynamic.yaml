# Experiment 1 of the seed paper (Sec. IV-A, "single dynamic obstacle environment"),
# exactly as the paper states it. Local ENU frame, metres, seconds.
#
# Paper: start (0, 0, 0), goal (100, 100, 100), "a maximum acceleration of 5 m/s2 and a
# flight speed of 5 m/s along all three axes", detection range 15 m; one dynamic obstacle
# r = 5 m at (10, 10, 20) moving (1, 1, 0) m/s; static obstacles r = 7, 5, 7 m at
# (40, 40, 40), (70, 70, 70), (80, 80, 80). Printed anchors: threat detected at 1.316 s,
# new velocity (5.18, 5.18, 4.69) m/s at 1.367 s, VOSC parameters (7.97, 45 deg,
# 55.9 deg, 23.07 deg).
name: paper-single-dynamic
frame: local_enu
vehicle:
  # "5 m/s along all three axes" is the velocity (5, 5, 5) on the diagonal route, whose
  # norm is 5*sqrt(3) = 8.66 m/s. max_speed bounds the NORM of the velocity, and the
  # printed VOSC parameter r = 7.97 lies on the speed sphere |v_U| = 8.66 m/s (it does not
  # work with |v_U| = 5), so the mission speed is 8.66 m/s, not 5.
  max_speed: 8.66     # m/s
  # "along all three axes" is read for BOTH limits (lead's decision): 5 m/s^2 on each
  # axis is a norm bound of 5*sqrt(3) = 8.66 m/s^2, the same reading as max_speed.
  # With 5 m/s^2 as a NORM bound the vehicle cannot clear static-40 (r = 7 m at
  # (40, 40, 40), on the route): its inflated surface (7 + 1.3 margin = 8.3 m) comes into
  # the 15 m sensing range only 15 - 8.3 = 6.7 m ahead, while stopping from 8.66 m/s
  # takes 8.66^2 / (2 x 5) = 7.5 m plus 0.87 m of reaction (0.1 s) = 8.4 m: `vosc
  # simulate` then enters static-40 by about 0.34 m. At 8.66 m/s^2 the stop takes
  # 4.33 + 0.87 = 5.2 m < 6.7 m.
  max_accel: 8.66     # m/s^2 = 5 m/s^2 along each axis (paper)
  body_radius: 0.0    # m: the paper treats the UAV as a point mass
  sensing_range: 15.0 # m (paper: 15 m detection / warning threshold)
route:                # straight line start -> goal, as in the paper
  - [0, 0, 0]
  - [100, 100, 100]
obstacles:
  # The dynamic obstacle. A vehicle flying the diagonal at (5,5,5) m/s first sees it at
  # |d| = 15 m at t = 1.316 s (the paper's detection time). Flying the straight route at
  # 8.66 m/s the vehicle passes 0.6 m outside the stated 5 m radius (t ~ 3.2 s near
  # (15.8, 15.8, 15.8)): inside the inflated 6.3 m, so a threat only with the margin.
  - {id: dyn-1, position: [10, 10, 20], velocity: [1, 1, 0], radius: 5.0}
  # Static obstacles, all three centred ON the straight route: the plain route goes
  # through their centres (at t ~ 8.0, 14.0 and 16.0 s at 8.66 m/s).
  - {id: static-40, position: [40, 40, 40], radius: 7.0}
  - {id: static-70, position: [70, 70, 70], radius: 5.0}
  - {id: static-80, position: [80, 80, 80], radius: 7.0}
planner:
  # The paper's printed figures need an effective radius of about 6.3 m for the 5 m
  # obstacle: with R = 5 m the velocity (5,5,5) is NOT inside the cone at detection
  # (beta 22.0 deg > alpha 19.5 deg), with R = 6.3 m it is, and the VOSC construction
  # then gives exactly (7.97, 45, 55.9, 23.07). The paper must have inflated the radius;
  # we put that extra 1.3 m here as the margin (R = radius + body + margin).
  margin: 1.3         # m
  # cruise_speed omitted = max_speed (8.66 m/s, the paper's (5,5,5)).
perception:
  position_noise: 0.0 # m: the paper's simulation has ideal perception
  rate: 20.0          # Hz
