"""ltmap_ros: Landmark-Tree Map teach-and-repeat navigation for omnidirectional cameras."""

__version__ = '0.1.0'
