# Camera of the real sample images MiniOmni1-2.jpg (small catadioptric) in
# ../shared/data/catadioptric.
# Format (every key, unit and meaning): the docstring of ltmap_ros/vision/camera.py.
# Measured from the images (ray-wise edge search + RANSAC circle fit, see test_real_images.py):
#   no dark rim: centre = the camera lens reflection (fitted circle r = 28 px at (364, 224));
#   the camera board reaches r ~ 45 px; the room ends at r ~ 212-215 px (beyond: the blurred
#   housing).
#   The ring below keeps a few pixels clear of both edges.
# NOT calibrated: no calibration of this camera is available, so fx, fy and xi are assumed
# (an ideal parabolic mirror, xi = 1, whose ring spans elevations -47..+30 deg:
# r = fx * tan(pi/4 + e/2)). Bearings are only as good as that assumption; rotations about the
# ring centre (the visual compass) do not depend on it.
model: unified
name: miniomni
width: 752                 # [px]
height: 480                # [px]
intrinsics:
  fx: 122.40               # [px] (assumed, see above)
  fy: 122.40               # [px] (assumed)
  cx: 364.0                # [px] principal point = measured ring centre
  cy: 224.0                # [px]
  skew: 0.0                # [px]
  xi: 1.0                  # [-] (assumed)
distortion:                # none assumed [-]
  k1: 0.0
  k2: 0.0
  p1: 0.0
  p2: 0.0
mask:
  center_u: 364.0          # ring centre column [px] (measured)
  center_v: 224.0          # ring centre row [px] (measured)
  inner_radius: 48.0       # camera's own reflection [px] (measured)
  outer_radius: 212.0      # mirror border [px] (measured)
mount:
  preset: mirror_up        # camera under the mirror, image up = forward (assumed)
