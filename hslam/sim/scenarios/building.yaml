# A large institutional building (after the shape of MIT's Killian Court logs, not a model of them):
# a 180 m x 110 m ring of 3 m corridors split by a cross corridor, rows of identical rooms behind
# identical doors along the south and north corridors (6 m apart in the west half, 7 m in the east),
# and long featureless corridors on the east, west and across, where the laser fixes no position along
# them. The route (1.5 km) drives the whole ring, then the west half, then the east half, over and over:
# three large loops, each closed only after hundreds of metres.
name: building
description: large building, 100 m featureless corridors, identical rooms; loops closed after 300-600 m
scans: 9000
seed: 0
clearance: 0.5
world:
  cell: 1.0
  rects:
    - {rect: [0, 0, 180, 110]}                                   # outer walls
    - {rect: [3, 3, 88.5, 107]}                                  # west block
    - {rect: [91.5, 3, 177, 107]}                                # east block (the cross corridor between)
    - {rect: [3, 3, 9, 9], step: [6, 0], count: [14, 1]}          # west rooms on the south corridor
    - {rect: [3, 101, 9, 107], step: [6, 0], count: [14, 1]}      # ... and on the north corridor
    - {rect: [91.5, 3, 98.5, 9], step: [7, 0], count: [12, 1]}    # east rooms on the south corridor
    - {rect: [91.5, 101, 98.5, 107], step: [7, 0], count: [12, 1]}  # ... and on the north corridor
    - {rect: [0, 30, 0.5, 30.6], step: [0, 25], count: [1, 3]}    # pillars on the west wall
  doors:
    - {at: [6, 3], step: [6, 0], count: 14, width: 1.0}
    - {at: [6, 107], step: [6, 0], count: 14, width: 1.0}
    - {at: [95, 3], step: [7, 0], count: 12, width: 1.0}
    - {at: [95, 107], step: [7, 0], count: 12, width: 1.0}
laser: {beams: 180, fov_deg: 180.0, resolution_deg: 1.0, max_range: 50.0, noise_std: 0.01,
        no_return: 81.91, rate_hz: 5.0}
motion:
  # the ring, the west half, the east half (then again)
  waypoints: [[1.5, 1.5], [178.5, 1.5], [178.5, 108.5], [1.5, 108.5], [1.5, 1.5], [90, 1.5], [90, 108.5],
              [1.5, 108.5], [1.5, 1.5], [90, 1.5], [178.5, 1.5], [178.5, 108.5], [90, 108.5], [90, 1.5]]
  loop: true
  speed: 1.0
  turn_rate_deg: 45.0
  corner_radius: 1.0
odometry: {trans_noise: 0.02, rot_noise: 0.05, rot_per_trans_noise: 0.005, scale_bias: 0.01,
           turn_bias: 0.02, drift_deg_per_m: 0.1}
