# Default camera of the synthetic world and of the generated bags: an ideal paracatadioptric
# camera (xi = 1, no distortion) under a mirror looking up, 640 x 640 px.
# Format (every key, unit and meaning): the docstring of ltmap_ros/vision/camera.py.
#   pixel radius r from the ring centre <-> elevation e: r = fx * tan(pi/4 + e/2)
#   inner_radius 84 px  -> e = -29.8 deg (below: the camera's own reflection)
#   horizon            -> r = 145 px
#   outer_radius 310 px -> e = +39.9 deg (beyond: the mirror border)
model: unified
name: catadioptric
width: 640                 # [px]
height: 640                # [px]
intrinsics:
  fx: 145.0                # [px]
  fy: 145.0                # [px]
  cx: 319.5                # principal point column [px] (image centre)
  cy: 319.5                # principal point row [px]
  skew: 0.0                # [px]
  xi: 1.0                  # mirror parameter [-]: 1 = parabolic mirror
distortion:                # OpenCV radial k1, k2 and tangential p1, p2 [-]
  k1: 0.0
  k2: 0.0
  p1: 0.0
  p2: 0.0
mask:
  center_u: 319.5          # ring centre column [px]
  center_v: 319.5          # ring centre row [px]
  inner_radius: 84.0       # camera's own reflection [px]
  outer_radius: 310.0      # mirror border [px]
mount:
  preset: mirror_up        # camera under the mirror: image up = forward (+x), right = left (+y)
  roll_deg: 0.0            # [deg]
  pitch_deg: 0.0           # [deg]
  yaw_deg: 0.0             # [deg]
