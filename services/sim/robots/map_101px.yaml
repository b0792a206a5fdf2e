description: the paper's robot and 360-degree sensor with maps of 101 px at 0.05 m (lidar_270's resolution alone)
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 360, range_m: 2.7, resolution_m: 0.05, size: 101}
slam_noise: false
