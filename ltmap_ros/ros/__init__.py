"""The ROS 2 face of ltmap_ros: thin rclpy nodes (teach, repeat, simulate, replay).

Each node module exposes ``main(args=None) -> int`` (the console script) and a node class
that wraps a plain, ROS-free class; ``common`` holds what they share. Importing this package
does not import rclpy.
"""
