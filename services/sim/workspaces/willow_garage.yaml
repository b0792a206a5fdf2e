# Willow Garage office building (real SLAM map, ROS navigation_tutorials), its south-west wing:
# small offices along a corridor, a second corridor, two open labs. 20 m x 20 m.
# Walls there are greyscale and dashed: only dark pixels are occupied, the rest of a wall reads
# unknown, which counts as an obstacle (see maps/willow_garage/SOURCE.md).
map: ../maps/willow_garage/map.yaml
crop: [3.0, 3.0, 23.0, 23.0]     # world metres: x_min, y_min, x_max, y_max
goal: [17.55, 10.85]             # world metres, clearance 1.5 m
start_distance: [1.0, 15.0]      # geodesic metres (the longest geodesic in the crop is about 45 m)
paint_seed: 0
