# Camera of the real sample images KaidanOmni1-3.jpg (Kaidan mirror) in
# ../shared/data/catadioptric.
# Format (every key, unit and meaning): the docstring of ltmap_ros/vision/camera.py.
# Measured from the images (ray-wise edge search + RANSAC circle fit, see test_real_images.py):
#   mirror border (inner edge of the black rim) fitted at r = 224.4 px, camera reflection at r
#   = 53.8 px, both centred within 0.7 px of (325.0, 245.6) on KaidanOmni1 and 2.
#   The ring below keeps a few pixels clear of both edges.
# NOT calibrated: no calibration of this camera is available, so fx, fy and xi are assumed
# (an ideal parabolic mirror, xi = 1, whose ring spans elevations -39..+30 deg:
# r = fx * tan(pi/4 + e/2)). Bearings are only as good as that assumption; rotations about the
# ring centre (the visual compass) do not depend on it.
model: unified
name: kaidan
width: 640                 # [px]
height: 480                # [px]
intrinsics:
  fx: 125.86               # [px] (assumed, see above)
  fy: 125.86               # [px] (assumed)
  cx: 325.0                # [px] principal point = measured ring centre
  cy: 245.6                # [px]
  skew: 0.0                # [px]
  xi: 1.0                  # [-] (assumed)
distortion:                # none assumed [-]
  k1: 0.0
  k2: 0.0
  p1: 0.0
  p2: 0.0
mask:
  center_u: 325.0          # ring centre column [px] (measured)
  center_v: 245.6          # ring centre row [px] (measured)
  inner_radius: 60.0       # camera's own reflection [px] (measured)
  outer_radius: 218.0      # mirror border [px] (measured)
mount:
  preset: mirror_up        # camera under the mirror, image up = forward (assumed)
