description: a small holonomic base (0.24 m) that slides to the subgoal without turning, camera low
body: {radius_m: 0.12}
motion: {kind: holonomic, tick_m: 0.25}
camera: {height_m: 0.3, hfov_deg: 90}
local_map: {fov_deg: 360, range_m: 2.7}
slam_noise: false
