# Parameters of the `replay` node (ros2 run ltmap_ros replay --ros-args --params-file
# install/ltmap_ros/share/ltmap_ros/config/replay.yaml -p bag:=PATH).
# Plays a recorded rosbag2 bag (MCAP via the mcap library, .db3 via rosbags) onto its topics,
# publishing the recorded CDR bytes unchanged. Topics whose message type is not installed are
# skipped with a warning. Services: ~/pause, ~/resume (std_srvs/Trigger). Publishes ~/state
# (std_msgs/String JSON, transient-local): state (waiting|playing|paused|finished|stopped),
# published, per-topic counts, skipped topics, loops, position_s, duration_s, rate, errors.
# Section '/**' applies to the node whatever it is named. Floats are written with a decimal
# point (5.0, not 5): a parameter's type is fixed when it is declared. The table is
# ltmap_ros.node_params.ReplayParameters (the single source of truth).
# live: a running node applies a change at once; restart: it takes the change and rebuilds what
# uses it; read-only: fixed once the node runs.
/**:
  ros__parameters:
    # Bag to play: a rosbag2 folder (metadata.yaml optional), a single .mcap file, or a .db3 file.
    # Required (the node refuses to start without it). (string, read-only)
    bag: ''
    # Playback speed factor: 2.0 plays twice as fast as recorded. (float, [0.001, 1000.0], live)
    rate: 1.0
    # Start again from start_offset after the last message. (bool, live)
    loop: false
    # Recorded topics to play; [] plays every topic. A name missing from the bag is an error.
    # (string array, read-only)
    topics: []
    # Topic renames, each 'recorded:=published', e.g. ['/camera/image_raw:=/image']. (The usual
    # --ros-args -r remappings work as well.) (string array, read-only)
    remap: []
    # Skip this much of the bag from its start [s]. (float, [0.0, inf], read-only)
    start_offset: 0.0
    # Publish the bag time on /clock (rosgraph_msgs/Clock) while playing; nodes with use_sim_time
    # then follow the bag's clock. (bool, read-only)
    publish_clock: false
    # How often /clock is published [Hz]. (float, [1.0, 1000.0], read-only)
    clock_frequency: 40.0
    # Reliability of the played topics: reliable (nothing lost on the way; a best-effort subscriber
    # still matches) or best_effort (as a live sensor). (string, one of best_effort|reliable,
    # read-only)
    qos_reliability: reliable
    # History depth of each played topic; 0 keeps all (nothing is ever dropped by the publisher: it
    # waits for slow reliable readers) [messages]. (int, [0, 10000], read-only)
    qos_depth: 10
    # Recorded topics published transient-local, so late subscribers still get them. (string array,
    # read-only)
    latched_topics: [/tf_static]
    # Wait until the played topics have at least this many subscriptions in total before playing; 0
    # starts at once [count]. (int, [0, 1000], read-only)
    wait_for_subscribers: 0
    # Before the first message, wait at most this long for discovery to match the subscribers that
    # are already running (until every played topic has one and no more come for a moment), so none
    # of them misses the first messages; 0 starts at once [s]. (float, [0.0, 600.0], read-only)
    discovery_timeout: 5.0
    # Start paused; call ~/resume to play. (bool, read-only)
    start_paused: false
    # How often ~/state is refreshed while playing; it is also published on every change of state
    # [s]. (float, [0.05, 60.0], read-only)
    state_period: 1.0
