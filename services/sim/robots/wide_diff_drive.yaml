description: a wide differential-drive base (0.6 m) that follows arcs at 10 Hz
body: {radius_m: 0.30}
motion: {kind: diff_drive, rate_hz: 10, max_v_mps: 0.5, max_omega_radps: 1.5}
camera: {height_m: 0.9, hfov_deg: 90}
local_map: {fov_deg: 360, range_m: 2.7}
slam_noise: false
