description: the paper's robot with a 270-degree local-map sensor at the paper's 51 px and 0.1 m (lidar_270's field of view alone)
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 270, range_m: 2.7}
slam_noise: false
