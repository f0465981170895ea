# A grid of 6 x 5 city blocks (80 m x 60 m), streets 15 m wide north-south and
# 12 m east-west, with shop fronts, parked cars and posts to match on. A car
# drives a 3.4 km route of nested loops over and over at street speed.
name: city
description: city blocks, a vehicle driving many loops at 8 m/s with a 75 m laser at 10 Hz
scans: 36500
seed: 0
clearance: 3.0
world:
  cell: 2.0
  rects:
    - {rect: [0, 0, 80, 60], step: [95, 72], count: [6, 5]}            # blocks
    - {rect: [20, -1.5, 35, 0], step: [95, 72], count: [6, 5]}         # shop fronts on south facades
    - {rect: [-1.5, 30, 0, 42], step: [95, 72], count: [6, 5]}         # porches on west facades
    - {rect: [52, 60, 60, 61.2], step: [95, 72], count: [6, 5]}        # kiosks on north facades
    - {rect: [81, 6, 82.8, 10.5], step: [95, 24], count: [5, 15]}      # parked cars
    - {rect: [93.5, 5, 94, 5.5], step: [95, 24], count: [5, 15]}       # posts
    - {rect: [10, 61, 10.6, 61.6], step: [95, 72], count: [6, 4]}      # trees on north sidewalks
    - {rect: [45, 61, 45.6, 61.6], step: [95, 72], count: [6, 4]}
laser: {beams: 361, fov_deg: 180.0, max_range: 75.0, noise_std: 0.03, no_return: 81.91, rate_hz: 10.0}
motion:
  # street centres: x = -7.5 + 95 i, y = -6 + 72 j
  waypoints: [[-7.5, -6], [277.5, -6], [277.5, 210], [87.5, 210], [87.5, 66], [467.5, 66], [467.5, 282],
              [182.5, 282], [182.5, 138], [562.5, 138], [562.5, 354], [-7.5, 354]]
  loop: true
  speed: 8.0
  turn_rate_deg: 60.0
  corner_radius: 6.0
odometry: {trans_noise: 0.03, rot_noise: 0.02, rot_per_trans_noise: 0.002, scale_bias: 0.004,
           turn_bias: 0.005, drift_deg_per_m: 0.003}
moving_objects:
  enabled: false
  objects:   # lanes 3-4 m beside the street centres, clear of parked cars and kiosks
    - {id: 0, shape: box, size: [4.5, 1.8], speed: 8.0, loop: true,
       waypoints: [[91, 69.5], [179, 69.5], [179, 134.5], [91, 134.5]]}
    - {id: 1, shape: box, size: [4.5, 1.8], speed: 7.0, loop: true,
       waypoints: [[60, -9.5], [273.5, -9.5], [273.5, 206.5], [-11, 206.5], [-11, -9.5]]}
    - {id: 2, shape: box, size: [12.0, 2.5], speed: 5.0, loop: true,
       waypoints: [[471.5, 69], [471.5, 285], [186.5, 285], [186.5, 69]]}
    - {id: 3, shape: circle, radius: 0.3, speed: 1.4, waypoints: [[100, 62], [170, 62]]}
    - {id: 4, shape: circle, radius: 0.3, speed: 1.3, waypoints: [[189.5, 80], [189.5, 130]]}
    - {id: 5, shape: circle, radius: 0.3, speed: 1.5, waypoints: [[290, 133.5], [360, 133.5]], start_delay: 60}
