# Intel Research Lab, Seattle (real SLAM map), its south-west corner: the west and south
# corridors around the courtyard and the rooms off them. 22 m x 22 m. The building is rotated
# about 15 degrees in the image. Thin laser streaks into the courtyard are dropped on load
# (free space the robot disk cannot reach becomes unknown; see maps/intel_lab/SOURCE.md).
map: ../maps/intel_lab/map.yaml
crop: [5.0, 4.0, 27.0, 26.0]     # world metres: x_min, y_min, x_max, y_max
goal: [14.65, 10.65]             # world metres: the corridor junction, clearance 1.3 m
start_distance: [1.0, 15.0]      # geodesic metres
paint_seed: 0
