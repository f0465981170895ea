# Two long, identical corridors with identical rooms behind identical doors,
# joined at both ends. The robot drives around: a true loop exists at the ends,
# and every stretch of one corridor looks like every other stretch of both,
# so a wrong loop closure looks right.
name: corridor
description: long repetitive walkway with identical doors; a loop exists, wrong loops look right
scans: 2500
seed: 0
clearance: 0.5
world:
  cell: 1.0
  rects:
    - {rect: [-2.5, 0, 102.5, 13]}                               # outer walls of the loop
    - {rect: [0, 2.5, 5, 6.5], step: [5, 4], count: [20, 2]}      # two rows of rooms between the corridors
    - {rect: [0, -4, 5, 0], step: [5, 0], count: [20, 1]}         # rooms south of the south corridor
    - {rect: [0, 13, 5, 17], step: [5, 0], count: [20, 1]}        # rooms north of the north corridor
  doors:
    - {at: [2.5, 0], step: [5, 0], count: 20, width: 1.0}
    - {at: [2.5, 2.5], step: [5, 0], count: 20, width: 1.0}
    - {at: [2.5, 10.5], step: [5, 0], count: 20, width: 1.0}
    - {at: [2.5, 13], step: [5, 0], count: 20, width: 1.0}
laser: {beams: 180, fov_deg: 180.0, resolution_deg: 1.0, max_range: 30.0, noise_std: 0.01,
        no_return: 81.91, rate_hz: 4.0}
motion:
  waypoints: [[-1.25, 1.25], [101.25, 1.25], [101.25, 11.75], [-1.25, 11.75]]
  loop: true
  speed: 0.8
  turn_rate_deg: 45.0
  corner_radius: 1.0
odometry: {trans_noise: 0.02, rot_noise: 0.03, rot_per_trans_noise: 0.005, scale_bias: 0.005,
           turn_bias: 0.01, drift_deg_per_m: 0.05}
moving_objects:
  enabled: false
  objects:
    - {id: 0, shape: circle, radius: 0.25, speed: 1.2, waypoints: [[5, 0.5], [95, 0.5]]}
    - {id: 1, shape: circle, radius: 0.25, speed: 1.0, waypoints: [[95, 12.5], [5, 12.5]], start_delay: 30}
    - {id: 2, shape: circle, radius: 0.3, speed: 0.7, waypoints: [[-1.9, 2], [-1.9, 11]]}
