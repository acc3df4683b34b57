# Fleet: a head-on pair on a line 10 m east of the origin, for the end-to-end test whose
# mock puts each vehicle's local origin at its own home (as PX4's EKF origin) and whose
# services move their positions into this shared frame with --origin.
name: fleet-pair-offset
frame: local_enu
vehicles:
  - id: a
    vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
    route: [[10, -15, 8], [10, 15, 8]]
  - id: b
    vehicle: {max_speed: 4.0, max_accel: 4.0, body_radius: 0.3, sensing_range: 15.0}
    route: [[10, 15, 8], [10, -15, 8]]
