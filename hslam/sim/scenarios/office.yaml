# Office floor: a ring corridor around two blocks of rooms, joined by a middle
# corridor, so the route closes several loops (around the west block, around
# the whole floor, and so around the east block).
name: office
description: rooms and corridors with several loops; indoor laser, slow robot
scans: 2000
seed: 0
clearance: 0.5
world:
  cell: 1.0
  rects:
    - {rect: [0, 0, 40, 30]}                              # outer walls
    - {rect: [3, 3, 10.5, 15], step: [7.5, 12], count: [2, 2]}   # west block: 4 rooms
    - {rect: [22, 3, 29.5, 15], step: [7.5, 12], count: [2, 2]}  # east block: 4 rooms
    - {rect: [0, 4, 0.5, 4.5], step: [0, 6], count: [1, 4]}      # pillars on the west wall
    - {rect: [39.5, 6, 40, 6.6], step: [0, 7], count: [1, 3]}    # cabinets on the east wall
    - {rect: [5, 0, 5.5, 0.4], step: [8, 0], count: [5, 1]}      # pillars on the south wall
    - {rect: [8, 29.4, 9.2, 30], step: [11, 0], count: [3, 1]}   # cabinets on the north wall
    - {rect: [21.0, 12, 21.6, 12.6]}                             # a pillar in the middle corridor
  doors:
    - {at: [6.75, 3], step: [7.5, 0], count: 2, width: 1.0}      # west block, south rooms
    - {at: [6.75, 27], step: [7.5, 0], count: 2, width: 1.0}     # west block, north rooms
    - {at: [18, 9], step: [0, 12], count: 2, width: 1.2}         # west block, east side
    - {at: [3, 21], width: 1.0}                                  # west block, west side
    - {at: [10.5, 9], step: [0, 12], count: 2, width: 0.9}       # between west rooms
    - {at: [22, 9], step: [0, 12], count: 2, width: 1.2}         # east block, west side
    - {at: [25.75, 3], step: [7.5, 0], count: 2, width: 1.0}     # east block, south rooms
    - {at: [33.25, 27], width: 1.0}                              # east block, north-east room
    - {at: [37, 21], width: 1.5}                                 # east block, east side
laser: {beams: 180, fov_deg: 180.0, resolution_deg: 1.0, max_range: 30.0, noise_std: 0.01,
        no_return: 81.91, rate_hz: 4.0}
motion:
  # Around the west block, then around the whole floor (closing the east block too).
  waypoints: [[1.5, 1.5], [20, 1.5], [20, 28.5], [1.5, 28.5], [1.5, 1.5], [38.5, 1.5], [38.5, 28.5], [1.5, 28.5]]
  loop: true
  speed: 0.6
  turn_rate_deg: 45.0
  corner_radius: 1.0
odometry: {trans_noise: 0.02, rot_noise: 0.03, rot_per_trans_noise: 0.005, scale_bias: 0.005,
           turn_bias: 0.01, drift_deg_per_m: 0.05}
moving_objects:
  enabled: false
  objects:
    - {id: 0, shape: circle, radius: 0.25, speed: 1.2, waypoints: [[19.2, 3.5], [19.2, 26.5]]}
    - {id: 1, shape: circle, radius: 0.25, speed: 1.0, waypoints: [[4, 2.3], [36, 2.3]], start_delay: 20}
    - {id: 2, shape: circle, radius: 0.3, speed: 0.8, waypoints: [[36, 27.7], [4, 27.7]]}
    - {id: 3, shape: box, size: [1.0, 0.6], speed: 0.5, waypoints: [[39.2, 4], [39.2, 26]]}   # a trolley
