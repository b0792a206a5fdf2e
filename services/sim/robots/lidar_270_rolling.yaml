description: lidar_270 keeping a rolling local map of what its 270-degree sensor saw this episode, as a ROS local costmap does
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 270, range_m: 4.0, resolution_m: 0.05, size: 101}
slam_noise: false
rolling_map: true
