# TurtleBot3 World (simulated map, turtlebot3_navigation2): the hexagonal arena with 3 x 3
# pillars, about 5.6 m x 5.2 m, cropped to its known area plus a margin. The arena is one open
# space, so it is cut into regions of at most 6 m^2 (pie slices around the pillars) to give the
# local-map descriptor floor colours to tell places apart, like a patterned floor mat.
map: ../maps/tb3_world/map.yaml
crop: [-3.5, -3.1, 3.2, 3.1]     # world metres: x_min, y_min, x_max, y_max
goal: [-0.55, -1.75]             # world metres, between the south pillars, clearance 0.65 m
start_distance: [1.0, 4.0]       # geodesic metres (the longest geodesic is about 5 m)
paint_seed: 0
rooms: {max_region_m2: 6.0, max_region_len_m: 3.5}
