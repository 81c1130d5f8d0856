# Parameters of the repeat node (ros2 run ltmap_ros repeat --ros-args --params-file ...)
# and of `ltmap repeat-sim --params config/repeat.yaml`. Every parameter, with what it does, its
# unit and its allowed range; the table is ltmap_ros.repeat.RepeatParameters (the single source
# of truth). Angles are in degrees here (*_deg) and radians inside the code.
# Budget strategy: mixed. No budget by default (max_entries: 0, prune_level: 0): the whole map is
# kept. When max_entries is set, mixed means: forget whole viewframes evenly along the route (the
# first and the last are kept) down to 1.5 times the budget, then landmarks of every leaf. Why not
# the paper's levels: with the paper's tree options (teach.yaml's defaults) the tree that camera
# images give is a deep chain with the oldest viewframes deepest, so cutting levels deletes whole
# stretches of the route (issue 9: 0 of 12 level-pruned 100 m runs arrived), while a 35 % mixed
# budget arrived in 20/20 runs each way (README, 20 seeds). For the paper's level pruning, add
# demo_pruned.yaml as a second --params-file: its tree options keep the tree wide enough to cut by
# level.
# live: a running node applies a change at once; restart: it takes the change and rebuilds what
# uses it; read-only: fixed once the node runs.
repeat:
  ros__parameters:
    # Topic of the omnidirectional camera images (sensor_msgs/Image mono8/bgr8/rgb8, or
    # sensor_msgs/CompressedImage if compressed). (string, read-only)
    image_topic: /camera/image_raw
    # Subscribe to sensor_msgs/CompressedImage instead of sensor_msgs/Image. (bool, read-only)
    compressed: false
    # QoS reliability of the image subscription: best_effort for a live camera, reliable when no
    # frame may be dropped (replaying a bag to teach a map). (string, one of best_effort|reliable,
    # read-only)
    image_reliability: best_effort
    # How views are rotated into the map frame: odometry (yaw of odom_topic), imu (orientation of
    # imu_topic), visual (ORB rotation estimate against the map), none (assume aligned). (string,
    # one of odometry|imu|visual|none, read-only)
    compass: odometry
    # nav_msgs/Odometry topic whose orientation yaw is the compass (compass: odometry). (string,
    # read-only)
    odom_topic: /odom
    # sensor_msgs/Imu topic whose orientation yaw is the compass (compass: imu). (string,
    # read-only)
    imu_topic: /imu
    # Largest step between two stamps of one input (images; compass messages) that is not a jump. A
    # compass stamp that repeats, goes back or jumps further is counted (~/state stamp_faults,
    # /diagnostics) and held until the next message confirms it; a confirmed step back resets the
    # image/compass pairing [s]. (float, [0.001, 1000000.0], read-only)
    stamp_jump_s: 2.0
    # Largest distance of an image stamp from the newest compass stamp that is not another clock;
    # an image farther away is counted (clock_mismatch) and paired with no compass reading. Above
    # the lag of the compass queue behind the images (a bag replayed fast into teach) [s]. (float,
    # [0.001, 1000000000.0], read-only)
    clock_offset_s: 300.0
    # Camera model YAML (see config/camera_catadioptric.yaml). Empty: the camera.yaml beside the
    # bag (ltmap teach), else the package's config/camera_catadioptric.yaml. (string, read-only)
    camera_yaml: ''
    # Largest number of ORB landmarks extracted per image. (int, [1, 100000], restart)
    orb_n_features: 800
    # FAST corner threshold of the ORB detector [grey levels]. (int, [1, 255], restart)
    orb_fast_threshold: 20
    # Scale factor between ORB pyramid levels. (float, [1.01, 4.0], restart)
    orb_scale_factor: 1.2
    # Number of ORB pyramid levels. (int, [1, 32], restart)
    orb_n_levels: 8
    # ORB border (no features closer to the image edge) [px]. (int, [0, 256], restart)
    orb_edge_threshold: 31
    # ORB descriptor patch size [px]. (int, [2, 256], restart)
    orb_patch_size: 31
    # The camera mask is eroded by this much before detection, so the mirror ring's own edges give
    # no corners [px]. (int, [0, 64], restart)
    orb_border_margin: 4
    # Rank ORB keypoints by the Harris score (else the FAST score). (bool, restart)
    orb_score_harris: true
    # Largest descriptor distance of a match used by the visual compass [bits]. (int, [0, 256],
    # restart)
    compass_max_hamming: 60
    # Fewest matches the visual compass needs; with fewer the last yaw is kept. (int, [2, 10000],
    # restart)
    compass_min_matches: 8
    # Visual compass: a match is an inlier if its bearings agree within this angle after rotation
    # [deg]. (float, [0.01, 90.0], restart)
    compass_inlier_angle_deg: 1.0
    # Visual compass: robust (RANSAC) iterations. (int, [1, 100000], restart)
    compass_iterations: 200
    # Visual compass: seed of its random sampling (results are reproducible). (int, [0,
    # 2147483647], restart)
    compass_seed: 0
    # The taught map (.ltmap) to repeat. (string, read-only)
    map_path: route.ltmap
    # Prune the loaded map to tree levels <= this before following it (root is 0). 0: the whole
    # map. (int, [0, 1000], read-only)
    prune_level: 0
    # Pruning by level (prune_level) keeps the route continuous: where kept viewframes would lie
    # more than this far apart along the route, it keeps the deeper nodes in between (the tree rule
    # prune_max_gap; needs positions on the viewframes). 0: as the map was taught
    # (tree_prune_max_gap_m, off unless set) [m]. (float, [0.0, 1000.0], read-only)
    prune_max_gap_m: 0.0
    # Pruning by level (prune_level) keeps every kept viewframe strong enough to follow: one
    # holding fewer landmarks than this keeps deeper nodes of its own path (the tree rule
    # prune_min_landmarks). 0: as the map was taught (tree_prune_min_landmarks, off unless set).
    # (int, [0, 2147483647], read-only)
    prune_min_landmarks: 0
    # Cut the loaded map by budget_strategy until it holds at most this many landmark entries
    # (after prune_level). 0: no budget [entries]. (int, [0, 2147483647], read-only)
    max_entries: 0
    # How max_entries is met: mixed (forget whole viewframes evenly along the route until 1.5 times
    # the budget, then landmarks of every leaf), viewframes (forget whole viewframes evenly,
    # keeping the first and last), levels (cut the deepest tree levels, the paper) or landmarks
    # (keep every viewframe, forget landmarks of the leaves). (string, one of
    # levels|viewframes|landmarks|mixed, read-only)
    budget_strategy: mixed
    # forward: from the start towards the end of the route; reverse: retrace it back home towards
    # its first viewframe. (string, one of forward|reverse, restart)
    direction: forward
    # Index of the viewframe the robot starts at; -1: localise in the map from the first images.
    # (int, [-1, 2147483647], restart)
    start: -1
    # Index of the goal viewframe; -1: the last viewframe (forward) or the first (reverse). (int,
    # [-1, 2147483647], restart)
    goal: -1
    # Start following as soon as the node runs (otherwise wait for ~/start). (bool, live)
    autostart: true
    # Robot type: differential (turns towards the homing direction, linear.x and angular.z) or
    # holonomic (moves along it, linear.x/y/z). (string, one of differential|holonomic, read-only)
    drive: differential
    # Speed limit of the command [m/s]. (float, [0.001, 10.0], live)
    max_linear_speed: 0.5
    # Turn rate limit of the command [rad/s]. (float, [0.001, 10.0], live)
    max_angular_speed: 1.0
    # Differential drive: turn rate per radian of heading error [1/s]. (float, [0.001, 100.0],
    # live)
    heading_gain: 1.5
    # Differential drive: with a larger heading error the robot only turns [deg]. (float, [1.0,
    # 180.0], live)
    turn_in_place_angle_deg: 45.0
    # Differential drive: drive backwards to a target behind the robot instead of turning round.
    # (bool, live)
    allow_backwards: false
    # Speed factor while homing on the goal viewframe (final approach). (float, [0.01, 1.0], live)
    approach_speed_fraction: 0.5
    # Weight of the previous homing direction in an exponential filter of the direction (0: no
    # filter). (float, [0.0, 0.99], live)
    homing_smoothing: 0.0
    # Steer by the translation direction of the epipolar constraint of the matched bearings
    # (independent of the landmark distances) instead of the secant homing vector, whose direction
    # leans towards near landmarks (the robot keeps a sideways offset from the taught path). (bool,
    # live)
    epipolar_homing: true
    # Use the epipolar direction while its conditioning (smallest / largest eigenvalue of the
    # constraint) is at most this; above (too close to the viewframe for the bearings to have
    # moved), the secant vector. (float, [0.001, 1.0], live)
    epipolar_max_conditioning: 0.1
    # What steers while the epipolar direction to the target is ill-conditioned (close to it):
    # secant (the secant homing vector, 15-30 deg off there), next (the epipolar direction to the
    # viewframe after the target, along the taught path, when well conditioned; else secant).
    # (string, one of secant|next, live)
    epipolar_fallback: next
    # An epipolar direction more than this off the secant homing vector is not used
    # (epipolar_fallback steers instead). 90: only a direction of the wrong sign (noise votes, a
    # robot on the viewframe); smaller also rejects a well-conditioned direction far off (two
    # viewframes close together), at the cost of the secant lean [deg]. (float, [1.0, 180.0], live)
    epipolar_max_secant_deg: 60.0
    # An epipolar direction to the target that epipolar_max_secant_deg rejects is used all the same
    # when the well-conditioned epipolar direction of the previous frame to the same target lies
    # within this angle of it (steady, unlike the sign-flipping direction the guard is for; the
    # secant vector can itself be 60-140 deg off a few metres from a target on a pruned map). 0:
    # off [deg]. (float, [0.0, 90.0], live)
    epipolar_steady_deg: 15.0
    # Publish geometry_msgs/TwistStamped (as Jazzy Nav2 does) instead of geometry_msgs/Twist.
    # (bool, read-only)
    stamped_cmd_vel: true
    # Topic of the velocity commands. (string, read-only)
    cmd_vel_topic: /cmd_vel
    # frame_id of TwistStamped commands and of ~/homing. (string, read-only)
    base_frame: base_link
    # Rate of the command timer (publishes the latest command, or zero when the images are stale)
    # [Hz]. (float, [0.1, 1000.0], read-only)
    control_rate: 20.0
    # The command drops to zero when the last image is older than this [s]. (float, [0.001, 60.0],
    # live)
    image_timeout: 0.5
    # Navigator: largest descriptor distance of a match [bits]. (int, [0, 256], restart)
    nav_max_hamming: 50
    # Navigator: largest bearing change of a match used for homing (the robot is displaced, so
    # bearings move; rejects mismatches). 0: no gate [deg]. (float, [0.0, 180.0], restart)
    nav_homing_max_angle_deg: 30.0
    # Navigator: Pseudo-Huber width b of the similarity, in chord length. (float, [1e-06, 10.0],
    # restart)
    nav_huber_b: 0.1
    # Navigator: a target viewframe counts as reached below this similarity. (float, [1e-09,
    # 100.0], restart)
    nav_arrival_threshold: 0.004
    # Navigator: the goal counts as reached below this similarity (<= nav_arrival_threshold).
    # (float, [1e-09, 100.0], restart)
    nav_goal_threshold: 0.0005
    # Navigator: an intermediate target also counts as reached after this many frames without a new
    # best similarity to it [frames]. (int, [1, 100000], restart)
    nav_advance_patience: 20
    # Navigator: once the similarity to the goal is below nav_goal_threshold, keep homing until
    # this many consecutive frames bring no new best similarity, then arrive (where the landmarks
    # around the goal are far, the threshold is crossed up to half a metre short of it). 0: arrive
    # on the first frame below the threshold. Stamped images count nav_goal_settle_seconds instead
    # [frames]. (int, [0, 100000], restart)
    nav_goal_settle_frames: 1
    # Navigator: the same as nav_goal_settle_frames for stamped images: arrive once this long has
    # passed since the last new best similarity to the goal (frames at a high rate would stop the
    # robot earlier). 0: count nav_goal_settle_frames [s]. (float, [0.0, 3600.0], restart)
    nav_goal_settle_seconds: 0.4
    # Navigator: near the goal, arrive after this many frames without a new best similarity
    # [frames]. (int, [1, 100000], restart)
    nav_goal_patience: 5
    # Navigator: the stall rule arrives only once the robot circles the goal (its homing directions
    # disagree), not already when the similarity is below nav_arrival_threshold (which can happen
    # metres short of the goal). (bool, restart)
    nav_goal_stall_needs_circling: true
    # Navigator: relative drop of the best similarity to a target that counts as progress in the
    # patience rules. (float, [0.0, 0.99], restart)
    nav_min_improvement: 0.02
    # Navigator: the robot counts as circling the goal when the mean of its recent unit homing
    # directions is shorter than this (0: test off). (float, [0.0, 1.0], restart)
    nav_circling_resultant: 0.5
    # Navigator: in the final approach, home on the goal viewframe's own entries (measured at the
    # goal) rather than its whole root-to-leaf path. (bool, restart)
    nav_goal_own_entries: true
    # Navigator: a frame with fewer matches is weak (no homing from it). (int, [1, 100000],
    # restart)
    nav_min_matches: 12
    # Navigator: this many consecutive weak frames -> lost (the robot stops) [frames]. (int, [1,
    # 100000], restart)
    nav_max_weak_frames: 20
    # Navigator: a viewframe counts as reached by the thresholds (and the goal as near) only when
    # at least this fraction of its entries matched; far away only landmarks that barely move
    # match, and their low cost looks like arrival. (float, [0.0, 1.0], restart)
    nav_arrival_min_match_fraction: 0.25
    # Navigator: after this many frames without progress towards the target, the viewframe within
    # nav_recover_window of it (before or after) that the view covers best becomes the target (a
    # robot that skipped too far ahead or drifted off homes on a place it can reach). 0: off
    # [frames]. (int, [0, 100000], restart)
    nav_recover_patience: 30
    # Navigator: viewframes on each side of the target tested by the recovery rule [viewframes].
    # (int, [1, 1000], restart)
    nav_recover_window: 8
    # Navigator: when the recovery rule (nav_recover_patience) finds the target itself the
    # best-covered viewframe near it, the robot is at the target but the similarity does not fall
    # below nav_arrival_threshold there: the viewframe after it becomes the target (tracked maps
    # stood on a viewframe for 200 frames without it). False: the target stays. (bool, restart)
    nav_recover_advances: true
    # Navigator: viewframes beyond the target tested each frame for skipping ahead. (int, [0,
    # 1000], restart)
    nav_lookahead: 1
    # Navigator: skip to a viewframe further along when its similarity is below this times the
    # target's. (float, [0.01, 1.0], restart)
    nav_skip_margin: 0.5
    # Navigator: step over viewframes holding fewer than nav_min_matches entries (never the target,
    # the goal excepted; not counted in nav_lookahead). On in the paper's simulation, where a level
    # cut leaves some with 3-4 entries; off here. (bool, restart)
    nav_skip_sparse: false
    # Navigator: an intermediate target holding fewer entries is not left by the similarity
    # thresholds (nav_arrival_threshold, nor nav_goal_threshold in nav_advance_when_passed), only
    # by passing it, circling or recovery. A level cut (prune_level) leaves viewframes holding only
    # far, shared landmarks that look reached metres early. 0: off (250 did not arrive more often
    # on level-2 cuts; whole camera maps hold 278 or more a viewframe, so it changes nothing
    # there). (int, [0, 100000], restart)
    nav_weak_viewframe_entries: 0
    # Navigator: leave an intermediate target for the next viewframe (by nav_arrival_threshold or
    # by skipping ahead) only once the robot has passed it: the direction to it no longer points
    # forwards along the taught path there (from the viewframes' stored teach positions). Where the
    # landmarks are far the similarity drops below the threshold metres early and the robot would
    # cut the bends. (bool, restart)
    nav_advance_when_passed: true
    # Navigator: nav_advance_when_passed also counts the target as passed when the direction to its
    # own entries (those measured at the target, as nav_home_on_own_entries homes on) no longer
    # points forwards, not only the direction to all its matched entries. Entries shared from other
    # viewframes point to where they were measured, which lies ahead when the route is driven
    # against the teach direction (tracked, identity-gated maps stalled on the way home without it:
    # 6/20 arrived, 20/20 with it). False: all the matched entries only. (bool, restart)
    nav_passed_own_entries: true
    # Navigator: home on the matched entries measured at the target viewframe itself (the next most
    # recent ones added while fewer than nav_min_matches), not on entries shared from earlier
    # viewframes, which point to where they were measured. (bool, restart)
    nav_home_on_own_entries: true
    # Navigator: after this many consecutive frames in which no viewframe near the target has
    # nav_relocalise_fraction of its landmarks matched (the robot was moved, or is far off the
    # route), localise again; no motion until it knows. Stamped images count nav_relocalise_seconds
    # instead. 0: off (both) [frames]. (int, [0, 100000], restart)
    nav_relocalise_frames: 2
    # Navigator: the nav_relocalise_frames rule in time, for stamped images (the repeat node, the
    # simulators): localise again once the stray frames have lasted this long (from the first stray
    # image to the current one; 0.4 s = 2 frames at 2.5 Hz, 5 at 10 Hz). 0: count
    # nav_relocalise_frames instead [s]. (float, [0.0, 3600.0], restart)
    nav_relocalise_seconds: 0.4
    # Navigator: while following, a view of which fewer than this fraction of the landmarks match
    # the previous view is a jump (the robot was moved): it localises again on that frame. Driving,
    # consecutive views share about half or more. 0: off. (float, [0.0, 1.0], restart)
    nav_relocalise_continuity: 0.25
    # Navigator: matched fraction of a viewframe below which a frame counts towards
    # nav_relocalise_frames (if it also dropped by nav_relocalise_drop). (float, [0.0, 1.0],
    # restart)
    nav_relocalise_fraction: 0.15
    # Navigator: a frame counts towards nav_relocalise_frames only when its matched fraction also
    # fell below this times that of the last frame that did not (a kidnap is a sudden drop, a
    # thinning map a gradual one). (float, [0.01, 1.0], restart)
    nav_relocalise_drop: 0.5
    # Navigator: bearing gate of the matches during localisation [deg]. (float, [0.01, 180.0],
    # restart)
    nav_localise_max_angle_deg: 20.0
    # Navigator: localisation descends into a tree node when this fraction of its landmarks match.
    # (float, [0.0, 1.0], restart)
    nav_localise_min_fraction: 0.3
    # Navigator: localisation also finds the heading of the compass frame against the map's (a vote
    # over the azimuth differences of descriptor matches, refined on the localised viewframe) and
    # turns the compass by it: the repeat need not share the teach run's odometry frame. (bool,
    # restart)
    nav_localise_heading: true
    # Navigator: heading corrections up to this are ignored (the compass stays as it is) [deg].
    # (float, [0.1, 180.0], restart)
    nav_localise_heading_tolerance_deg: 10.0
    # Navigator: partial root-to-node paths kept per tree level while localising. (int, [1,
    # 100000], restart)
    nav_localise_beam_width: 8
