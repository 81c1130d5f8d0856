# Camera of the real sample images VMRImage0-1.jpg in ../shared/data/catadioptric.
# Format (every key, unit and meaning): the docstring of ltmap_ros/vision/camera.py.
# Measured from the images (ray-wise edge search + RANSAC circle fit, see test_real_images.py):
#   mirror border fitted at r = 454.0 px centred (516.4, 383.9) on both images (it leaves the
#   image at the top and bottom); camera reflection (lens + dark mount) ends at r = 79.9 px.
#   The ring below keeps a few pixels clear of both edges.
# NOT calibrated: no calibration of this camera is available, so fx, fy and xi are assumed
# (an ideal parabolic mirror, xi = 1, whose ring spans elevations -53..+30 deg:
# r = fx * tan(pi/4 + e/2)). Bearings are only as good as that assumption; rotations about the
# ring centre (the visual compass) do not depend on it.
model: unified
name: vmr
width: 1024                # [px]
height: 768                # [px]
intrinsics:
  fx: 258.65               # [px] (assumed, see above)
  fy: 258.65               # [px] (assumed)
  cx: 516.4                # [px] principal point = measured ring centre
  cy: 384.0                # [px]
  skew: 0.0                # [px]
  xi: 1.0                  # [-] (assumed)
distortion:                # none assumed [-]
  k1: 0.0
  k2: 0.0
  p1: 0.0
  p2: 0.0
mask:
  center_u: 516.4          # ring centre column [px] (measured)
  center_v: 384.0          # ring centre row [px] (measured)
  inner_radius: 86.0       # camera's own reflection [px] (measured)
  outer_radius: 448.0      # mirror border [px] (measured)
mount:
  preset: mirror_up        # camera under the mirror, image up = forward (assumed)
