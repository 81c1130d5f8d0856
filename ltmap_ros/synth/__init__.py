"""The synthetic camera world: boards, routes, rendering, robot kinematics, closed-loop repeat.

Kept import-light on purpose: importing :mod:`ltmap_ros.synth` loads no OpenCV, matplotlib or
ROS; import the submodules (``ltmap_ros.synth.world``, ``ltmap_ros.synth.render``, ...) you need.
``synth.bag`` records a drive through the world as a rosbag2 bag, ``synth.repeat_sim`` and
``synth.batch`` repeat taught maps in closed loop (``ltmap repeat-sim``).
"""
