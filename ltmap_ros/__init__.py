"""ltmap_ros: Landmark-Tree Map teach-and-repeat navigation for omnidirectional cameras."""

import os

# The map's matrix products are small (hundreds of landmarks): BLAS threads only add contention
# with the camera, ORB and DDS threads, and on 2 cores made matching ~50x slower. A value the
# user set wins. This runs before any ltmap_ros module imports numpy.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

__version__ = '0.1.0'
