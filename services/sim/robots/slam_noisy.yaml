description: the paper's robot whose local maps carry SLAM error (LocalMapNoise's defaults)
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 360, range_m: 2.7}
slam_noise: true
