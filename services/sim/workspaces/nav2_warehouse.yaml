# Nav2 "warehouse" Gazebo world (simulated map), its south half: three long shelf rows and the
# aisles around them. 24 m x 24 m. Shelves are unknown blocks outlined by occupied pixels:
# unknown counts as an obstacle (see maps/nav2_warehouse/SOURCE.md). The map is 0.03 m per
# pixel; resampling to 0.1 m keeps a cell occupied if any pixel centre in it is.
map: ../maps/nav2_warehouse/map.yaml
crop: [-15.1, -25.0, 8.9, -1.0]  # world metres: x_min, y_min, x_max, y_max
goal: [-5.45, -12.25]            # world metres: middle of the west aisle, clearance 2.4 m
start_distance: [1.0, 15.0]      # geodesic metres
paint_seed: 0
