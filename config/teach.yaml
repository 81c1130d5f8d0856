# Parameters of the teach node (ros2 run ltmap_ros teach --ros-args --params-file ...)
# and of `ltmap teach BAG --params config/teach.yaml`: both read this file, so a bag taught
# offline and the same bag replayed into the node give the same map. Every parameter, with what
# it does, its unit and its allowed range; the table is ltmap_ros.teach.TeachParameters (the
# single source of truth). Angles are in degrees here (*_deg) and radians inside the code.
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
teach:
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
    # read-only)
    compass_max_hamming: 60
    # Fewest matches the visual compass needs; with fewer the last yaw is kept. (int, [2, 10000],
    # read-only)
    compass_min_matches: 8
    # Visual compass: a match is an inlier if its bearings agree within this angle after rotation
    # [deg]. (float, [0.01, 90.0], read-only)
    compass_inlier_angle_deg: 1.0
    # Visual compass: robust (RANSAC) iterations. (int, [1, 100000], read-only)
    compass_iterations: 200
    # Visual compass: seed of its random sampling (results are reproducible). (int, [0,
    # 2147483647], read-only)
    compass_seed: 0
    # Where the map is saved (~/save_map, and on shutdown). (string, live)
    map_path: route.ltmap
    # Frame of the viewframe markers (~/viewframes): the frame the compass yaw and the stored
    # positions are in. (string, live)
    map_frame: odom
    # Keep only tree levels <= this (root is 0); set at run time it prunes at once. 0: no pruning.
    # (int, [0, 1000], live)
    prune_level: 0
    # Landmark entry budget kept while teaching (after each insert the map is cut by
    # budget_strategy until it fits). 0: no budget [entries]. (int, [0, 2147483647], live)
    max_entries: 0
    # How max_entries is kept: mixed (forget whole viewframes evenly along the route until 1.5
    # times the budget, then landmarks of every leaf), viewframes (forget whole viewframes evenly,
    # keeping the first and last; kept ones stay intact), levels (cut the deepest tree levels, the
    # paper; loses whole stretches of a route whose tree is a deep chain) or landmarks (keep every
    # viewframe, forget landmarks of the leaves). (string, one of
    # levels|viewframes|landmarks|mixed, live)
    budget_strategy: mixed
    # Tree: largest descriptor distance of the same landmark in two viewframes [bits]. (int, [0,
    # 256], read-only)
    tree_max_hamming: 50
    # Tree: largest bearing change of the same landmark ('same element' gate: landmarks that move
    # less are shared by consecutive viewframes) [deg]. (float, [0.01, 180.0], read-only)
    tree_max_angle_deg: 2.0
    # Tree: a latest child sharing fewer landmarks than this fraction of the view's remaining ones
    # counts as sharing nothing (a new sibling, keeps the tree wide). 0: the paper (one shared
    # landmark splits the child). (float, [0.0, 1.0], read-only)
    tree_min_shared_view_fraction: 0.0
    # Tree: a latest inner child of which at least this fraction is shared is not split; its
    # unshared landmarks move down into its children and the view goes on into it. 1: the paper
    # (only a contained child is descended into). (float, [0.01, 1.0], read-only)
    tree_push_down_fraction: 1.0
    # Tree: pruning by level (prune_level, budget_strategy: levels) keeps the whole first and last
    # viewframe (start and goal). Stored in the map, so repeat honours it too. False: the paper.
    # (bool, read-only)
    tree_prune_keeps_ends: false
    # Tree: pruning by level (prune_level, budget_strategy: levels) keeps the route continuous:
    # where kept viewframes would lie more than this far apart along the route, the cut goes deeper
    # there (needs positions on the viewframes). Stored in the map, so repeat honours it too. 0:
    # off, the paper [m]. (float, [0.0, 1000.0], read-only)
    tree_prune_max_gap_m: 0.0
    # Tree: pruning by level keeps every kept viewframe strong enough to follow: one holding fewer
    # landmarks than this keeps deeper nodes of its own path. Stored in the map, so repeat honours
    # it too. 0: off, the paper. (int, [0, 2147483647], read-only)
    tree_prune_min_landmarks: 0
    # Tree: a second bearing gate for landmarks with (nearly) identical descriptors: a tracked
    # landmark keeps its first descriptor, so it stays one element of the tree while its bearing
    # drifts up to this far (used when larger than tree_max_angle_deg). 0: off, the paper [deg].
    # (float, [0.0, 180.0], read-only)
    tree_identity_max_angle_deg: 0.0
    # Tree: largest descriptor distance of the identity gate (0: identical descriptors, what
    # tracking gives). At most tree_max_hamming [bits]. (int, [0, 256], read-only)
    tree_identity_max_hamming: 0
    # Track landmarks through every frame: largest bearing change of one landmark between
    # consecutive frames (a tracked landmark keeps the descriptor of its first sighting). 0: no
    # tracking [deg]. (float, [0.0, 180.0], read-only)
    track_max_angle_deg: 0.0
    # Largest descriptor distance between consecutive sightings of a tracked landmark [bits]. (int,
    # [0, 256], read-only)
    track_max_hamming: 50
    # A tracked landmark missed in up to this many consecutive frames keeps its track when seen
    # again (0: a track ends at its first miss) [frames]. (int, [0, 100], read-only)
    track_max_gap: 0
    # Store only landmarks tracked through at least this many frames (needs track_max_angle_deg >
    # 0; frames are decided that many frames late). 1: all. (int, [1, 1000], read-only)
    min_track_frames: 1
    # The route's first and final viewframes keep every tracked landmark, however short its track
    # (min_track_frames applies to the others): they are the goals of a repeat, and a view of
    # long-tracked, mostly far landmarks changes too little near them to stop on. False:
    # min_track_frames applies to every viewframe. (bool, read-only)
    min_track_keeps_ends: false
    # A landmark whose bearing has moved less than this since its track began (far, or seen too
    # briefly to tell) is stored only if tracked through at least min_steady_track_frames frames:
    # drops far landmarks whose track broke and came back as a new identity (needs
    # track_max_angle_deg > 0). 0: off [deg]. (float, [0.0, 180.0], read-only)
    steady_track_angle_deg: 0.0
    # Frames a steady track (steady_track_angle_deg) must have been seen in, counted as for
    # min_track_frames. (int, [1, 1000], read-only)
    min_steady_track_frames: 1
    # Acquire a new viewframe when the similarity (Pseudo-Huber cost) to the last one exceeds this.
    # (float, [1e-09, 100.0], live)
    acquire_threshold: 0.004
    # Pseudo-Huber width b of the similarity, in chord length of the bearing change. (float,
    # [1e-06, 10.0], live)
    acquire_huber_b: 0.1
    # Largest descriptor distance of a match between the current and the last acquired view [bits].
    # (int, [0, 256], live)
    acquire_max_hamming: 50
    # Largest bearing change of a match between the current and the last acquired view [deg].
    # (float, [0.01, 180.0], live)
    acquire_max_angle_deg: 20.0
    # Acquire a new viewframe when fewer landmarks than this match the last one. (int, [0, 100000],
    # live)
    acquire_min_matches: 20
    # Acquire a new viewframe when fewer than this fraction of the last one's landmarks match.
    # (float, [0.0, 1.0], live)
    acquire_min_match_fraction: 0.3
    # Bits of each landmark descriptor the saved map keeps: 256 (whole ORB descriptors), 128 or 64
    # (their first bits; the map file stores 16 or 8 bytes a descriptor instead of 32, format 4,
    # and repeat compares those bits with its Hamming thresholds scaled to them). The map is taught
    # with whole descriptors; the next save writes the shortened copy [bits]. (int, [64, 256],
    # live)
    map_descriptor_bits: 256
