# City-scale outdoor driving (Wang 2004's Navlab11 values): 160 m x 200 m
# submaps at 0.2 m, a new one 40 m from the boundary; a 50-80 m laser.
grid:
  resolution: 0.2
submaps:
  policy: boundary
  width: 160.0
  height: 200.0
  margin: 40.0
  seed_path: 24.0       # 3 s of street driving
  max_path: 0.0          # Wang 2004's rule alone: a new submap only near the boundary
preprocess:
  max_range: 75.0
  free_cap: 40.0
  matcher_subsample: 0.2
matcher:
  smoothing_sigma: 0.2
local:
  match_range: 60.0
  refresh_distance: 2.0    # a 60 m likelihood window: rebuilt every few scans, not every one
  min_window_xy: 0.4
  max_window_xy: 1.5
  min_window_deg: 2.0
  max_window_deg: 10.0
loops:
  every_path: 16.0
  cloud_path: 8.0
  pair_cooldown_path: 160.0  # at street speed: one constraint per submap pair every 20 s
  cloud_subsample: 0.4
  min_window_xy: 1.0
  sigma_xy: 0.1
  reach: 10.0
  max_cached: 4          # branch-and-bound grids of 160 m x 200 m submaps are ~25 MB each
store:
  budget_mb: 256.0       # finished submaps beyond this are spilled to disk
