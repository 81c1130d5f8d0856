"""The paper's Section III: the bearing-only simulation and its evaluation (``ltmap evaluate``).

Kept import-light on purpose: importing :mod:`ltmap_ros.paper` loads no matplotlib or ROS;
import the submodules (``ltmap_ros.paper.simulation``, ``ltmap_ros.paper.evaluate``) you need.
"""
