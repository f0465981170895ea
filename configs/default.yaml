# hslam default config: every key with its default and meaning.
# Works on indoor logs hslam has never seen; beam angles and ranges come from the log.
reader:  # log readers
  format: auto  # log format; auto = guess from the file's content (gzip/text CARMEN, ROS1 magic, ROS2 dir/.db3/.mcap)
  on_error: skip  # bad records: skip = warn, count in stats and go on; strict = raise at the first one
  beam_angles: log  # beam angles: log = from the message (FLASER has none: means carmen); carmen = 180/181 beams 1 deg apart, 360/361 beams 0.5 deg apart, from -90 deg; spread = evenly over fov_deg
  fov_deg: 180.0  # field of view in degrees for beam_angles=spread (and carmen with other beam counts)
  no_return_range: 80.0  # readings at or above this (or at/above the message's range_max) are no-return misses: free space up to preprocess.free_cap, no hit; it sets each scan's range_max, metres
  detect_no_return: true  # look in the log's first no_return_probe_s for a no-return value below no_return_range (readings piling up at the log's largest value on many beams: hslam.io.no_return) and read those readings as no-returns, with a warning naming it; false = every reading below no_return_range is a return
  no_return_probe_s: 120.0  # ... the seconds of the log's start that search reads
  scan_topic: null  # bags: LaserScan topic; null = the only one (an error lists them if several)
  odom_topic: null  # bags: nav_msgs/Odometry topic; null = the only one, or /odom among several (a warning names the others: a filter's output such as /odometry/filtered is often in another frame); an error lists them when several and none is /odom
  laser: front  # CARMEN: which laser to yield; front = FLASER/ROBOTLASER1/RAWLASER1, rear = RLASER/ROBOTLASER2/RAWLASER2
  odom_source: auto  # bags: odometry from nav_msgs/Odometry (odom), from /tf odom->base (tf), or auto = odom if present
  odom_time_offset: 0.0  # seconds added to a scan's stamp before odometry is looked up there
  laser_offset: null  # T_base_laser [x, y, theta]; null = from the log (bags: the scan's frame looked up in the /tf_static tree; CARMEN: PARAM robot_frontlaser_offset)
  base_frame: base_link  # bags: the robot base frame the laser offset and the odometry refer to
  odom_frame: auto  # bags: the odometry frame (parent of the base in /tf when odom_source is tf); auto = odom, or where /tf has no transform from odom, the one frame whose /tf transform moves the base (robot_pose_ekf's odom_combined), with a warning
  given_poses: auto  # CARMEN: are FLASER pose fields a given (corrected) path? auto = yes if they differ from the odometry fields somewhere or the log carries NEFF records (written by SLAM, not by robots)
  max_pending: 2000  # scans buffered while waiting for odometry past their stamp; beyond it the oldest gets the last odometry
preprocess:  # ranges to points
  max_range: null  # crop returns beyond this (m) to misses; null = keep every return
  free_cap: 10.0  # how far free space is marked along no-return beams (m)
  matcher_subsample: 0.05  # voxel size for thinning the matcher's points (m); 0 = keep all
grid:  # log-odds occupancy grids (Wang 2004, eqs. 3.12-3.13, after Elfes)
  resolution: 0.05  # cell size (m)
  p_hit: 0.7  # p(occupied | a return ends in the cell)
  p_miss: 0.4  # p(occupied | a beam passes through the cell)
  p0: 0.5  # prior occupancy probability of an unseen cell
  l_min: -2.0  # lower clamp of a cell's log-odds
  l_max: 3.5  # upper clamp of a cell's log-odds
  hit_margin: 0.1  # a return frees no cell within this distance before its end (m): the near half of the obstacle's thickness in the inverse sensor model, so range noise does not erode surfaces from the viewer's side
  grow_chunk: 10.0  # a growing grid (mapping with known poses) extends by at least this much (m)
matcher:  # correlative scan matcher
  covariance_window_xy: 0.15  # branch and bound takes a match's covariance from the score surface within this x, y half-width of its best pose, metres (and a match asked for without a window searches this one)
  covariance_window_deg: 5.0  # ... and within this heading half-width, degrees
  angular_step_deg: 0.0  # heading step in degrees; 0 = automatic, arccos(1 - r^2 / (2 d_max^2))
  min_angular_step_deg: 0.1  # lower bound on the automatic heading step, degrees
  smoothing_sigma: 0.05  # std of the likelihood blur around obstacles, metres
  weight_by_occupancy: false  # scale the likelihood by the nearest obstacle's occupancy probability
  motion_prior: true  # add temperature * log Gaussian motion prior to the real-time score
  prior_sigma_xy: 0.1  # std of the motion prior in x and y, metres
  prior_sigma_theta_deg: 5.0  # std of the motion prior in heading, degrees
  temperature: 0.05  # mean-likelihood score per nat: log posterior = score / T + log prior
  covariance_floor: 0.5  # covariance std floor as a fraction of a cell (x, y) and of the heading step
  refine: true  # refine the best lattice pose off-lattice on the bilinear likelihood
  refine_levels: 4  # halvings of the refinement pattern search (first step half a cell)
  bnb_depth: 7  # branch-and-bound levels; the coarsest block is 2^(depth-1) cells wide
  saliency_distance: 0.5  # a distinct other peak is at least this far from the best, metres ...
  saliency_angle_deg: 10.0  # ... or at least this many degrees from the best heading
  saliency_margin: 0.2  # the distinct-peak search stops this far below the best score (caps saliency)
local:  # local SLAM: search windows, match acceptance
  window_sigmas: 3.0  # search window half-width in standard deviations of the motion prior
  min_window_xy: 0.1  # smallest search half-width in x and y (m)
  max_window_xy: 0.5  # largest search half-width in x and y (m)
  min_window_deg: 3.0  # smallest angular search half-width (deg)
  max_window_deg: 15.0  # largest angular search half-width (deg)
  match_range: 20.0  # only the part of the submap within this distance of the robot is matched against, and only the returns within it go into the loop closer's query cloud and (lidar-only) are scored by the real-time matches (m)
  refresh_distance: 0.1  # rebuild the likelihood grid after the scans inserted since cover this path (m) ...
  refresh_angle_deg: 10.0  # ... or this much turning (deg)
  min_points: 20  # scans with fewer hit points are not matched (the prior is kept)
  min_score: 0.05  # matches scoring below this are rejected and the prior kept (a low mean likelihood mostly means little overlap, e.g. sparse outdoor scans a metre apart: the motion prior keeps such a match near the odometry)
  velocity_candidate: auto  # also match around the last corrected motion (constant velocity) and keep the better score: on_failure = only when the odometry prior's match is rejected, always = every scan (twice the matching); auto = the odometry source's own choice (always for kiss_icp: it loses track on 2D scans; never for wheel)
  lidar_heading_window_deg: 30.0  # lidar-only motion sources (constant_velocity, kiss_icp): branch and bound, without the motion prior, over this heading half-width (deg) around each motion hypothesis (the source's, the last corrected motion, standing still); the best heading seeds the real-time match (a robot turning in place turns tens of degrees between scans, and a constant-velocity guess is wrong at each start and stop of a turn); 0 = off
  lidar_hypothesis_margin: 0.05  # ... the match at another hypothesis's position (standing still, back at the scan before) replaces the one at the source's prior only when its score (mean likelihood) is higher by this much: in a featureless corridor the best pose is anywhere along it and the prior's speed is the only evidence
  lidar_ambiguity: true  # ... and when the match at another hypothesis scores within that margin of the one kept, the scan cannot tell the two positions apart: their spread (weighted by the other's chance, from the scores) is added to the covariance of the next submap's pose, so loops can move the chain where local SLAM had to guess (fr-clinic's corridors, where something walking ahead holds the scans still: all relations 0.397 -> 0.147 m)
  lidar_search_range: 10.0  # ... the wide search uses the scan's points within this range (m; all when fewer than min_points are): it only has to find the right basin, and its heading step and the grid it pools grow with the range; 0 = every point
  lidar_heading_step: 0.1  # ... its heading step moves the farthest point used by this much (m; the real-time match then refines at the matcher's own step)
  lidar_back_path: 0.5  # ... the hypotheses include being back where each scan of the last this many metres of path was (Intel delivers bursts of scans late, stamped up to 0.4 m after where they were taken) ...
  lidar_back_turn_deg: 45.0  # ... and of the last this much turning (deg)
  lidar_reach: 1.5  # lidar-only: the wide search also covers every position within this distance (m) of the last pose (at most lidar_max_speed times the time since the last scan), and a best pose outside every hypothesis's window is matched again where it is and wins by the hypothesis margin: Radish's scans are a metre apart and their step jumps between 0 and 1 m, beyond every guess's window; 0 = off ...
  lidar_max_speed: 1.5  # ... the robot's top speed (m/s) ...
  lidar_reach_saliency: 0.05  # ... and only a pose that stands this much (mean likelihood) above the wide search's best distinct other peak (matcher.saliency_*): along a corridor the poses a metre apart score alike, and a jump there is a guess (fr-clinic: the search's wins had a median saliency of 0.04, Radish's 0.2)
  lidar_fill_gap: 1.0  # lidar-only: the map is also given points along the segment between the returns of two adjacent beams less than this far apart (m; 0 = off): a wall seen at a grazing angle is otherwise a dotted line whose dots a scan taken anywhere along the wall lands on again, so matches hold the robot still in a corridor (sim office and corridor, starting at speed, stood still along their whole first corridor); the matches and the loop closer's query cloud still score the returns alone ...
  lidar_fill_turn_deg: 10.0  # ... and whose segment turns by at most this much (deg) from the one before or after: a surface's returns line up, the two sides of a depth edge do not ...
  lidar_fill_incidence_deg: 70.0  # ... and that the beams see at least this far from its normal (deg): only a grazing surface is sampled more sparsely than the beams are spaced, and its dots are what a scan taken further along lands on
  edge_fraction: 0.8  # a wheel-odometry match this close to its search window's heading edge (fraction of the half-width) ...
  edge_searches: 2  # ... is searched again around itself, up to this many times, kept while it scores higher, if the window is narrower than window_sigmas heading stds of the prior scaled by the odometry's measured disagreement with the matches: the odometry model is then too optimistic for this robot (MIT's heading is wrong by 2-3 deg per scan), while where the odometry has agreed with the matches (fr-clinic: 0.2 deg) a match at the edge is a wrong one; 0 = off
  edge_min_disagreement: 1.5  # ... and only where that disagreement is at least this many prior stds: the odometry is clearly worse than modelled (fr079's fits the model, at 1.0; MIT's is at 1.2-2.5)
  disagreement_path: 10.0  # ... that disagreement: the heading corrections of the matches to the odometry, in prior stds, over the last this many metres of path (m)
  reach_margin: 0.5  # a short-range laser (its reach, the longest return so far, under preprocess.free_cap): the real-time match leaves out the returns within this of the reach; the map has not yet seen as far ahead as they lie, so they pull the match back (a 3.5 m laser's matched path came out 12 % short); 0 = match every return (m)
  skip_first_scans: 1  # scans inserted at the prior before matching starts in a new log
  still_trans: 0.002  # odometry steps shorter than this (m) and ...
  still_rot_deg: 0.05  # ... turning less than this (deg) mean the robot stood still: keep the pose, insert nothing
submaps:  # submap extent and lifecycle
  policy: boundary  # when a new submap starts: near the grid's boundary (Wang 2004), after a path length, or a scan count
  width: 40.0  # submap extent along its x axis (m)
  height: 40.0  # submap extent along its y axis (m)
  margin: 12.0  # boundary policy: start a new submap when the robot is this close to the boundary (m)
  max_distance: 20.0  # distance policy: path length per submap (m)
  max_scans: 400  # scan_count policy: scans per submap
  max_path: 15.0  # any policy: also start a new submap after this path length (m), bounding the drift a rigid submap carries; 0 = off
  seed_path: 2.0  # the scans of the last this many metres of path are re-inserted into a new submap, so the matcher never faces an empty grid
  drift_trans_per_sqrt_m: 0.012  # translation std between consecutive submaps per square root of the metres travelled in the first (m/sqrt(m)): local SLAM's drift is a random walk, so a chain of submaps accumulates the same variance over a path whatever the submaps' size
  drift_rot_deg_per_sqrt_m: 0.15  # rotation std between consecutive submaps per square root of the metres travelled (deg/sqrt(m))
  drift_rot_deg_per_rad: 0.25  # rotation std between consecutive submaps per radian turned (deg/rad)
  drift_floor: 0.01  # floor of the translation std between consecutive submaps (m)
  drift_odometry_scale: 0.02  # the wheel odometry's scale error as a fraction (wheel odometry is calibrated to 1-3 %): where the scans do not fix the position (along a featureless corridor) the odometry does, and its scale error grows with the path so travelled, not as a random walk; the link to the next submap gets this fraction of that part of the motion as std along it (0 = off)
dynamic:  # moving-object layer (Wang 2004, sec. 3.5, Figure 3.25)
  enabled: true  # keep a moving-object layer per submap (map_moving.png); map.png leaves moving cells out. It only watches: the trajectory is the same without it
  free_below: -0.3  # a cell whose log-odds is below this is free (one beam through an unseen cell makes it -0.41): a return there moved in
  occupied_above: 0.8  # a cell whose log-odds is above this is confidently occupied (one return in an unseen cell makes it 0.85): a beam through it moved out
  moving_max: 10.0  # upper clamp of a cell's moving evidence (events)
  mark_min: 1.0  # moving evidence (events) from which a cell not confidently occupied is moving
  noise_radius: 0.05  # registration noise (m): a return moved in only if no cell within this distance (plus noise_angle_deg's share) holds occupancy evidence, and a beam moves no cell out within it before its return's end
  noise_angle_deg: 0.5  # ... and the heading noise (deg): at range r the moved-in distance grows by r tan(noise_angle_deg)
odometry:  # motion prior
  source: auto  # motion prior: auto = wheel odometry when the log has it, else constant_velocity (lidar-only: with local SLAM's wide heading search it matches kiss_icp's accuracy on the Freiburg logs, faster)
  trans_noise_per_m: 0.05  # std of translation error per metre travelled
  rot_noise_per_rad: 0.1  # std of rotation error per radian turned
  rot_noise_per_m: 0.02  # std of rotation error (rad) per metre travelled
  min_trans_sigma: 0.02  # floor of the translation std per step (m)
  min_rot_sigma_deg: 1.0  # floor of the rotation std per step (deg)
  estimate_time_offset: true  # wheel odometry: estimate its time offset to the laser from the first scans (sets reader.odom_time_offset)
  calibration_s: 120.0  # the log's first this many seconds of local SLAM estimate the odometry time offset
  max_time_offset: 0.3  # largest odometry time offset considered (s)
  velocity_timing: auto  # constant_velocity: scale the last motion by the time since the last scan (stamps) or repeat it per scan (scans); auto = stamps while the recent scan intervals are regular, else scans (Intel's stamps jitter from 1 ms to 0.9 s while its scans come at a steady rate)
  velocity_smoothing_s: 3.0  # constant_velocity: the translation guessed is the exponential average of the corrected ones over this time constant (s), the heading the last step's; 0 = the last step alone (in a featureless corridor that is a random walk: fr-clinic lidar-only lost track on 559 scans, 7 with 3 s)
  scale_warning: 0.05  # wheel odometry: warn when, over the run's straight steps, the matches moved this fraction further or less far than the odometry said (report.json odom_scale: matched metres per odometry metre); the map follows the laser. The Freiburg logs read 0.97 (intel, fr079), 1.01 (fr-clinic), 1.02 (mit-csail); a wrong wheel diameter or a laser range in the wrong unit reads further off; 0 = never
  kiss_voxel_size: 0.1  # kiss-icp voxel size (m)
  kiss_max_range: 30.0  # kiss-icp max range (m)
loops:  # loop detection and the global EKF
  enabled: true  # detect and close loops (hslam run --no-loops turns it off)
  every_path: 0.5  # try to close loops after this much path since the last try (m) ...
  every_angle_deg: 20.0  # ... or this much turning (deg)
  min_submap_gap: 2  # candidates are submaps at least this many before the active one
  cloud_path: 2.0  # the query cloud stacks the scans of the last this many metres of path
  max_candidates: 3  # candidates verified per attempt (the most likely first)
  min_overlap: 0.5  # verify only candidates that observed this fraction of the cloud at the predicted pose
  reach: 2.0  # a candidate must have observed cells within this distance of the robot (m)
  window_sigmas: 3.0  # search half-width in sigmas of the predicted relative pose
  min_window_xy: 0.5  # smallest loop search half-width in x, y (m); no largest: an uncertain prediction is searched over its whole region, up to the candidate's extent
  min_window_deg: 5.0  # smallest loop search half-width in heading (deg); at most 180
  confirm_xy: 1.0  # a match found in a window wider than this (m) ...
  confirm_deg: 10.0  # ... or than this (deg) is applied only when a later, independent query cloud matches the same relative pose (a wide window offers more chances for a wrong peak)
  confirm_within: 5.0  # a pending match waits at most this many query-cloud lengths of path for its confirmation, and a match the gate refused as long for an independent one that agrees with it
  min_score: 0.4  # accept a loop only when the mean likelihood of the cloud is at least this (a match in a narrow window, a wide one, or one confirming a pending match)
  min_score_wide: 0.55  # a match in a window wider than confirm_xy or confirm_deg scoring at least this waits for one confirmation ...
  wide_confirmations: 2  # ... and one scoring between min_score and min_score_wide for this many: a wide window holds more wrong peaks, so a weaker match needs more independent clouds agreeing on it
  min_saliency: 0.08  # accept only when (best - best distinct other) / best is at least this
  gate_probability: 0.999  # chi-square (3 dof) gate of the innovation
  joint_sigma_ratio: 1.5  # two matches from independent query clouds that agree, both refused by the gate, are applied together (the filter's prediction is what is wrong) only when each is within this many times the gate's Mahalanobis distance: the filter's stds may be this much too small, no more (a street of identical blocks aliases consecutive clouds alike, far outside the gate); 0 = never
  sigma_xy: 0.03  # floor of the loop measurement std in x, y (m)
  sigma_deg: 0.5  # floor of the loop measurement std in heading (deg)
  drift_weight: 1.0  # how much of both submaps' internal drift covariance is added to a loop's covariance
  pair_cooldown_path: 3.0  # after an accepted loop between two submaps, travel this far (m) before adding another
  origin_sigma: 0.001  # prior std of the first submap's pose (m, and rad)
  angular_step_deg: 0.5  # heading step of the loop search (deg); the best is refined off-lattice
  cloud_subsample: 0.1  # voxel size thinning the query cloud (m)
  max_cached: 16  # branch-and-bound grids kept in memory (least recently used dropped)
store:  # finished submaps: memory budget and spilling
  budget_mb: 512.0  # finished submaps kept in memory up to this size (MB); the rest are spilled to disk
  spill_dir: null  # where spilled submaps go, in a folder of each run's own removed at its end; null = the system's temporary folder (the checkpoint folder when checkpointing)
output:  # what hslam run writes
  mosaic_resolution: null  # cell size of the mosaic (m); null = the submaps' cell size
  write_submaps: true  # write every submap (log-odds crop and world pose) to DIR/submaps/
  figures: true  # write the figures (submap boundaries, before/after loop closing, open-loop map)
  figure_format: png  # file format of submaps.* and loop_closing.* (hslam run --figure-format); maps stay PNG
  progress: true  # show a progress bar on a terminal
