description: the paper's robot with its camera at 0.5 m and a 60-degree view (the first-person teacher's input changes)
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.5, hfov_deg: 60}
local_map: {fov_deg: 360, range_m: 2.7}
slam_noise: false
