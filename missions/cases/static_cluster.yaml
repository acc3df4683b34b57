# Hard case: a cluster of static spheres around x = 40..60 m. Two of them sit ON the route
# (centres (45, 0, 10) and (58, 0, 10)), the others close the obvious sideways and vertical
# escapes. It is passable: a straight line at y = +8 m or y = -8 m (z = 10 m) clears every
# sphere by 0.8 m / 1.3 m, one over the top at z = 19.5 m by 0.7 m (body radius included).
# Straight route at 5 m/s: it enters "on-route-1" at t ~ 8.3 s (x ~ 41.7 m) and
# "on-route-2" at t ~ 10.9 s (x ~ 54.7 m).
name: case-static-cluster
frame: local_enu
vehicle: {max_speed: 5.0, max_accel: 5.0, body_radius: 0.3, sensing_range: 15.0}
route:
  - [0, 0, 10]
  - [100, 0, 10]
obstacles:
  - {id: on-route-1, position: [45, 0, 10], radius: 3.0}
  - {id: on-route-2, position: [58, 0, 10], radius: 3.0}
  - {id: above-1, position: [47, 0, 16], radius: 2.5}
  - {id: below-1, position: [47, 0, 4], radius: 2.5}
  - {id: north-1, position: [50, 4.5, 10], radius: 2.0}
  - {id: south-1, position: [52, -4.5, 11], radius: 2.0}
  - {id: north-2, position: [60, 5, 12], radius: 2.5}
