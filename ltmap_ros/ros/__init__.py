"""The ROS 2 face of ltmap_ros: thin rclpy nodes (teach, repeat, simulate, replay).

Each node module exposes ``main(args=None) -> int`` (the console script) and a node class
that wraps a plain, ROS-free class. What they share, by concern: ``qos`` (QoS profiles),
``parameters`` (a node parameter table of :mod:`ltmap_ros.params` declared on the node),
``conversions`` (images, yaw, twists, time, JSON state), ``diagnostics`` (error counting) and
``runner`` (the ``main()`` pattern and shutdown signals). Importing this package does not
import rclpy.
"""
