# Fleet: four vehicles swap places across a square, all through its centre at the same
# time (an antipodal swap in a plane): each pair is head-on, and the two pairs cross at
# right angles. Every vehicle avoids its peers as cooperative obstacles that take half
# of the avoidance (reciprocity, docs/fleet.md); without that they would meet at the
# centre at t ~ 5.5 s.
name: fleet-swap-4
frame: local_enu
vehicles:
  - id: a
    vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
    route: [[0, -20, 10], [0, 20, 10]]
  - id: b
    vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
    route: [[0, 20, 10], [0, -20, 10]]
  - id: c
    vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
    route: [[-20, 0, 10], [20, 0, 10]]
  - id: d
    vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
    route: [[20, 0, 10], [-20, 0, 10]]
reciprocity: {share: 0.5}
