# Experiment 3 of the seed paper (Sec. IV-B, randomized indoor setting).
# Local ENU frame, metres, seconds.
#
# Paper: 10 x 10 x 3 m workspace, start (0.5, 0.5, 0.1), goal (9.5, 9.5, 1.0), max speed
# 2 m/s, sensing range 2 m, max acceleration 6 m/s^2, body radius 0.2 m, obstacles of
# radius 0.4 m (contact at 0.6 m centre distance), 2 to 8 randomly placed moving obstacles,
# 10 seeds each. The per-count results (Table 3) are lost; the paper reports 100 % success.
#
# This file holds the densest setting (8 obstacles). The bench varies `count` (2..8) and
# the seed (Mission.with_seed / world(seed)). Obstacle speeds are not given in the paper:
# we draw them uniformly in [0.2, 1.0] m/s (slower than the 2 m/s vehicle).
# Random obstacles never start within 0.4 + 0.2 + 0.5 = 1.1 m of the start or goal and
# bounce inside the room (their surfaces stay inside the 10 x 10 x 3 m box).
#
# The start is 0.1 m above the floor with a 0.2 m body radius: the vehicle stands on the
# floor; there is no floor collision model, the geofence only bounds the route points.
name: paper-random-indoor
frame: local_enu
vehicle:
  max_speed: 2.0      # m/s (paper)
  max_accel: 6.0      # m/s^2 (paper)
  body_radius: 0.2    # m (paper)
  sensing_range: 2.0  # m (paper)
route:
  - [0.5, 0.5, 0.1]
  - [9.5, 9.5, 1.0]
random_obstacles:
  count: 8            # the paper's largest count (2..8)
  seed: 9             # chosen so the straight route is threatened: flying it at 2 m/s,
                      # rnd-3 touches the vehicle at t ~ 2.9 s near (4.5, 4.5, 0.5) and
                      # rnd-7 at t ~ 4.3 s near (6.5, 6.5, 0.7); rnd-1 and rnd-2 pass within
                      # 0.3 m. (Only about 1 seed in 4 threatens the straight route at all.)
  bounds: {min: [0, 0, 0], max: [10, 10, 3]}   # the room, m
  radius: 0.4         # m (paper)
  speed: [0.2, 1.0]   # m/s, our choice (not in the paper)
planner:
  spacing: 1.0        # m: control points every metre in a 10 m room (default 5 m is too coarse)
geofence: {min: [0, 0, 0], max: [10, 10, 3]}
perception:
  position_noise: 0.0 # m
  rate: 20.0          # Hz
