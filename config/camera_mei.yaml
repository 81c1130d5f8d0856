# Camera of the real sample images imgMei_001.jpg (Mei calibration toolbox sample) in
# ../shared/data/catadioptric.
# Format (every key, unit and meaning): the docstring of ltmap_ros/vision/camera.py.
# Measured from the images (ray-wise edge search + RANSAC circle fit, see test_real_images.py):
#   mirror border fitted at r = 354.9 px centred (643.5, 522.0); camera reflection r = 49.8 px
#   centred 3.6 px away at (641.4, 519.1).
#   The ring below keeps a few pixels clear of both edges.
# NOT calibrated: no calibration of this camera is available, so fx, fy and xi are assumed
# (an ideal parabolic mirror, xi = 1, whose ring spans elevations -58..+30 deg:
# r = fx * tan(pi/4 + e/2)). Bearings are only as good as that assumption; rotations about the
# ring centre (the visual compass) do not depend on it.
model: unified
name: mei
width: 1280                # [px]
height: 1024               # [px]
intrinsics:
  fx: 201.50               # [px] (assumed, see above)
  fy: 201.50               # [px] (assumed)
  cx: 643.5                # [px] principal point = measured ring centre
  cy: 522.0                # [px]
  skew: 0.0                # [px]
  xi: 1.0                  # [-] (assumed)
distortion:                # none assumed [-]
  k1: 0.0
  k2: 0.0
  p1: 0.0
  p2: 0.0
mask:
  center_u: 643.5          # ring centre column [px] (measured)
  center_v: 522.0          # ring centre row [px] (measured)
  inner_radius: 58.0       # camera's own reflection [px] (measured)
  outer_radius: 349.0      # mirror border [px] (measured)
mount:
  preset: mirror_up        # camera under the mirror, image up = forward (assumed)
