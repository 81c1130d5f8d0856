"""Simulation: the paper's bearing-only world and experiments, and the synthetic camera world.

Kept import-light on purpose: importing :mod:`ltmap_ros.sim` loads no OpenCV, matplotlib or
ROS; import the submodules (``ltmap_ros.sim.paper``, ``ltmap_ros.sim.evaluate``) you need.
"""
