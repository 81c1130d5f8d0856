# Parameters of the `simulate` node (ros2 run ltmap_ros simulate --ros-args --params-file
# install/ltmap_ros/share/ltmap_ros/config/simulate.yaml).
# The synthetic world in closed loop: subscribes /cmd_vel (geometry_msgs/TwistStamped, or Twist
# with stamped_cmd_vel: false) and publishes at the camera rate /camera/image_raw
# (sensor_msgs/Image mono8), /odom (nav_msgs/Odometry, ground truth), /imu (sensor_msgs/Imu:
# orientation, angular velocity, gravity), optionally /clock, and ~/state (std_msgs/String JSON,
# transient-local: frame, time_s, x, y, z, yaw, stale, command_age_s, commands, bad_commands).
# Section '/**' applies to the node whatever it is named. Floats are written with a decimal
# point (5.0, not 5): a parameter's type is fixed when it is declared. The table is
# ltmap_ros.node_params.SimulateParameters (the single source of truth). Angles in degrees here.
# live: a running node applies a change at once; restart: it takes the change and rebuilds what
# uses it; read-only: fixed once the node runs.
/**:
  ros__parameters:
    # World and route seed: the same seed as `ltmap make-bag --seed` gives the same world and
    # route. (int, [0, 2147483647], read-only)
    seed: 0
    # Route shape: random (seeded, smooth, loop-free), straight (along +x) or s_curve. (string, one
    # of random|straight|s_curve, read-only)
    route_kind: random
    # Route length [m]. (float, [1.0, 10000.0], read-only)
    route_length_m: 100.0
    # World kind: street (boards at every range, a skyline) or indoor (corridors and halls, walls
    # 1.5-6 m from the route, no skyline); as `ltmap make-bag --world`. (string, one of
    # street|indoor, read-only)
    world: street
    # Camera model YAML; '' uses the package's config/camera_catadioptric.yaml. (string, read-only)
    camera_yaml: ''
    # Where the robot starts: route_start or route_end (looking along the route as it was driven
    # when taught), or explicit (start_x, start_y, start_yaw_deg). (string, one of
    # route_start|route_end|explicit, read-only)
    start: route_start
    # Start this far left of the route (right if negative); route_start/route_end only [m]. (float,
    # [-100.0, 100.0], read-only)
    start_lateral_offset_m: 0.0
    # Added to the route direction at the start; route_start/route_end only [deg]. (float, [-180.0,
    # 180.0], read-only)
    start_yaw_offset_deg: 0.0
    # Explicit start x in the world frame [m]. (float, read-only)
    start_x: 0.0
    # Explicit start y in the world frame [m]. (float, read-only)
    start_y: 0.0
    # Explicit start heading [deg]. (float, [-180.0, 180.0], read-only)
    start_yaw_deg: 0.0
    # Camera rate = simulation rate; every frame advances the simulated time by 1/rate [Hz].
    # (float, [0.5, 100.0], read-only)
    rate: 10.0
    # Kinematics: differential (uses linear.x and angular.z) or holonomic (full 3D twist). (string,
    # one of differential|holonomic, read-only)
    drive: differential
    # Commands are clipped to this speed [m/s]. (float, [0.01, 20.0], live)
    max_linear_speed: 1.0
    # Commands are clipped to this turn rate [rad/s]. (float, [0.01, 20.0], live)
    max_angular_speed: 1.5
    # The robot stops when the last /cmd_vel is older than this, in simulated time [s]. (float,
    # [0.01, 60.0], live)
    command_timeout: 0.5
    # Subscribe geometry_msgs/TwistStamped (as Jazzy's Nav2 publishes) instead of
    # geometry_msgs/Twist. (bool, read-only)
    stamped_cmd_vel: true
    # QoS reliability of /camera/image_raw: best_effort as a live camera, reliable when no frame
    # may be lost (a best-effort subscriber matches either). (string, one of best_effort|reliable,
    # read-only)
    image_reliability: best_effort
    # Publish the simulated time on /clock and stamp every message with it (the other nodes then
    # need use_sim_time: true); otherwise stamps are the node's clock. (bool, read-only)
    publish_clock: false
    # Additive Gaussian pixel noise [grey levels]. (float, [0.0, 100.0], read-only)
    noise_std: 2.0
    # Gaussian blur of the optics; 0.0: none [px]. (float, [0.0, 20.0], read-only)
    blur_sigma_px: 0.6
    # Multiplies the scene's grey levels (a lighting change). (float, [0.01, 10.0], read-only)
    brightness_gain: 1.0
    # Occluding sectors (people next to the robot) drawn at random azimuths in every frame [count].
    # (int, [0, 16], read-only)
    occluders: 0
    # Frame of the /odom poses. (string, read-only)
    odom_frame: odom
    # Robot frame: /odom child frame and /imu frame. (string, read-only)
    base_frame: base_link
    # Frame id of the images. (string, read-only)
    camera_frame: camera
