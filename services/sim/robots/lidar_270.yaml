description: the paper's robot with a 270-degree 4 m lidar for its local map, 101 pixels at 0.05 m
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 270, range_m: 4.0, resolution_m: 0.05, size: 101}
slam_noise: false
