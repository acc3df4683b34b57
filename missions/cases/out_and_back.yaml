# Out and back: the survey shape flown most, going out and coming back to the start, here
# past a static sphere standing on the route, met on the way out and again on the way back.
# The goal is the start: it counts only once the route has been flown (progress along the
# global trajectory at its end), and the summary lists when each waypoint was passed.
# Straight route at 5 m/s: through the sphere at x = 28.5-31.5 m on both legs
# (t ~ 6 s and t ~ 18 s).
name: case-out-and-back
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [60, 0, 10]
  - [0, 0, 10]
obstacles:
  - {id: post, position: [30, 0, 10], radius: 1.5}
