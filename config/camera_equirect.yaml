# An equirectangular (cylindrical) panorama covering the same elevation band as the default
# catadioptric camera, 0.5 deg per pixel. Format: the docstring of ltmap_ros/vision/camera.py.
# Column u: azimuth pi - 2 pi (u + 0.5) / width (centre column = +x forward, u grows to the
# right); row v: elevation from max_elevation_deg (top) to min_elevation_deg (bottom).
model: equirectangular
name: equirect
width: 720                 # 360 deg of azimuth [px]
height: 140                # [px]
min_elevation_deg: -30.0   # bottom image edge [deg]
max_elevation_deg: 40.0    # top image edge [deg]
mount:
  preset: identity         # camera frame = base_link (x forward, y left, z up)
