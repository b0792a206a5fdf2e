# The paper's robot, exactly as the simulator has always had it (services.core.body.PAPER,
# the camera of services.sim.render, LocalMapSensor()).
description: the paper's robot, a 0.36 m disk that turns on the spot then moves 0.5 m
body: {radius_m: 0.18}
motion: {kind: turn_then_move}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 360, range_m: 2.7}
slam_noise: false
