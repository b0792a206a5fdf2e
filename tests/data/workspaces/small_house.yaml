# One wing of the AWS RoboMaker Small House (a TurtleBot3 SLAM map, MIT-0), cropped: a room of
# about 7 m x 9 m cut in two by a long counter, open at both ends, a bed in the north half.
# Not shipped: the smoke test's workspace YAML with its own ROS map (tests/data/maps/small_house/).
map: ../maps/small_house/map.yaml
goal: [-4.7, -3.4]              # world metres, the open floor of the south half
start_distance: [1.0, 6.0]      # geodesic metres
rooms: {max_region_m2: 8.0, max_region_len_m: 4.0}   # the two halves in floor patches of <= 8 m^2
