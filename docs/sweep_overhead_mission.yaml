# A near-empty run for measuring a sweep engine's per-task overhead (docs/benchmarks.md):
# the paper's room, but the goal is 5 cm from the start and one random obstacle stays
# at least 1.1 m away, so a run is set-up, a few planner steps and the summary.
name: sweep-overhead
frame: local_enu
vehicle: {max_speed: 2.0, max_accel: 6.0, body_radius: 0.2, sensing_range: 2.0}
route:
  - [0.5, 0.5, 0.1]
  - [0.55, 0.5, 0.1]
random_obstacles:
  count: 1
  seed: 0
  bounds: {min: [0, 0, 0], max: [10, 10, 3]}
  radius: 0.4
  speed: [0.2, 1.0]
planner: {spacing: 1.0}
geofence: {min: [0, 0, 0], max: [10, 10, 3]}
