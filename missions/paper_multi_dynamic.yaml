# Experiment 2 of the seed paper (Sec. IV-B, "multi-dynamic obstacle environments").
# Local ENU frame, metres, seconds.
#
# Paper: start (0, 0, 0), goal (100, 100, 20), maximum speed 10 m/s, cruise ("advances
# towards the target ... at a speed of 5 m/s") 5 m/s, detection range 15 m, two dynamic
# obstacles whose parameters (Table 2) are LOST in our copy. Printed anchors: avoidance
# velocities (1.442, 1.442, 4.564) m/s for 1.89 s, then (3.46, 3.58, 0.368) m/s for
# 4.55 s; path 149.002 m, 29.6 s. (The straight route is 143.18 m long.)
#
# The two obstacles below are OUR choice, made so that each really threatens the straight
# route: a vehicle flying the straight line at 5 m/s from t = 0 (route direction
# u = (0.698, 0.698, 0.140)) meets each of them dead centre:
#   dyn-1 crosses the route from the north-west side, level, at 2.12 m/s; its centre is on
#         the route at t = 6 s, route point (20.95, 20.95, 4.19) (30 m along the route).
#         Straight flight passes 0.0 m from its centre (radius 3 m); starting from rest
#         at 5 m/s^2 the vehicle is 0.5 s late and still passes ~1.0 m from the centre.
#   dyn-2 comes from ahead-right, slowly climbing, at 1.66 m/s; its centre is on the route
#         at t = 18 s, route point (62.86, 62.86, 12.57) (90 m along the route).
#         Straight flight passes 0.0 m from its centre (radius 4 m), ~0.6 m when starting
#         from rest.
# Neither is inside the 15 m sensing range at t = 0 (32.5 m and 104 m away).
# tests/unit/test_mission_files.py recomputes these encounters.
name: paper-multi-dynamic
frame: local_enu
vehicle:
  max_speed: 10.0     # m/s (paper)
  max_accel: 5.0      # m/s^2: not stated for experiment 2; the paper's 5 m/s^2 of experiment 1 taken as a
                      # norm bound here (experiment 1 reads it per axis, 8.66: see that file; at
                      # 5 m/s^2 this mission still flies without contact, so the stricter reading stays)
  body_radius: 0.0    # m: point mass, as in experiment 1
  sensing_range: 15.0 # m (paper)
route:
  - [0, 0, 0]
  - [100, 100, 20]
obstacles:
  # start = meeting point - velocity * meeting time
  - {id: dyn-1, position: [11.952, 29.952, 4.190], velocity: [1.5, -1.5, 0.0], radius: 3.0}
  - {id: dyn-2, position: [89.861, 53.861, 3.572], velocity: [-1.5, 0.5, 0.5], radius: 4.0}
planner:
  cruise_speed: 5.0   # m/s (paper: "at a speed of 5 m/s")
  margin: 1.3         # m: the same inflation as reconstructed from experiment 1
perception:
  position_noise: 0.0 # m: ideal perception, as in the paper
  rate: 20.0          # Hz
