# The user-study maze of the Reality Fusion paper (Sec. "User study"), as the simulator and the
# generated 3DGS scene see it. Loaded by rf.sim.maze.load_maze into rf.sim.maze.MazeConfig.
#
# World frame: metres, z up, origin on the floor at the maze centre, x towards the "east" wall
# (the one with the two exits of routes A/B), y towards the "north" wall.
#
# The paper gives: a 2.2 m x 2.2 m maze with four symmetrical entrances; inside, three
# 0.6 m x 0.15 m obstacles forming two 0.6 m x 0.875 m passages; the scanned volume around it is
# about 3.7 x 3.7 x 1.5 m. 3 x 0.15 + 2 x 0.875 = 2.2, so the obstacles stand in one row across
# the maze (against the west wall, at the centre, against the east wall), splitting it into a
# north and a south half joined by the two passages. The entrances (0.4 m wide) sit in the east
# and west walls, one per half, mirror-symmetric about both axes. Wall thickness, height and
# entrance width are not in the paper: chosen here. Box faces are exact; every box stands on the
# floor (z from 0 to height_m).

room:
  size_x_m: 3.7
  size_y_m: 3.7
  height_m: 1.5
  wall_thickness_m: 0.1          # room walls are boxes outside the room volume; only their inner faces show

boxes:
  # Outer maze walls: inner faces at |x| = 1.1 and |y| = 1.1, 0.05 m thick, 0.4 m high.
  - {name: wall_north,        kind: wall,     min_xy: [-1.15, 1.10],  max_xy: [1.15, 1.15],   height_m: 0.4, color: [0.80, 0.30, 0.25]}
  - {name: wall_south,        kind: wall,     min_xy: [-1.15, -1.15], max_xy: [1.15, -1.10],  height_m: 0.4, color: [0.25, 0.40, 0.85]}
  - {name: wall_east_north,   kind: wall,     min_xy: [1.10, 0.90],   max_xy: [1.15, 1.10],   height_m: 0.4, color: [0.30, 0.70, 0.35]}
  - {name: wall_east_middle,  kind: wall,     min_xy: [1.10, -0.50],  max_xy: [1.15, 0.50],   height_m: 0.4, color: [0.30, 0.70, 0.35]}
  - {name: wall_east_south,   kind: wall,     min_xy: [1.10, -1.10],  max_xy: [1.15, -0.90],  height_m: 0.4, color: [0.30, 0.70, 0.35]}
  - {name: wall_west_north,   kind: wall,     min_xy: [-1.15, 0.90],  max_xy: [-1.10, 1.10],  height_m: 0.4, color: [0.85, 0.70, 0.20]}
  - {name: wall_west_middle,  kind: wall,     min_xy: [-1.15, -0.50], max_xy: [-1.10, 0.50],  height_m: 0.4, color: [0.85, 0.70, 0.20]}
  - {name: wall_west_south,   kind: wall,     min_xy: [-1.15, -1.10], max_xy: [-1.10, -0.90], height_m: 0.4, color: [0.85, 0.70, 0.20]}
  # The three 0.6 m x 0.15 m obstacles; between them the two 0.875 m wide, 0.6 m long passages.
  - {name: obstacle_west,     kind: obstacle, min_xy: [-1.10, -0.30], max_xy: [-0.95, 0.30],  height_m: 0.4, color: [0.70, 0.35, 0.75]}
  - {name: obstacle_centre,   kind: obstacle, min_xy: [-0.075, -0.30], max_xy: [0.075, 0.30], height_m: 0.4, color: [0.95, 0.50, 0.15]}
  - {name: obstacle_east,     kind: obstacle, min_xy: [0.95, -0.30],  max_xy: [1.10, 0.30],   height_m: 0.4, color: [0.20, 0.70, 0.75]}

texture:
  floor_color: [0.72, 0.70, 0.66]
  floor_tile_m: 0.25             # checker tiles with a dark grid line at every tile edge
  floor_checker_amp: 0.12        # brightness difference between neighbouring tiles
  floor_tint_per_m: [0.10, 0.08] # +red per metre of +x, +blue per metre of +y: position reads from colour
  grid_line_m: 0.018            # wide enough to survive as splats (~1.5 cm spacing on the floor)
  grid_line_amp: 0.45
  wall_stripe_m: 0.1             # vertical ticks every 0.1 m along maze walls (distance reads at a glance)
  wall_band_height_m: [0.15, 0.2]  # a pale horizontal band on maze walls (the horizon at camera height)
  wall_checker_amp: 0.10
  room_colors:                   # inner faces of the room walls: +x, -x, +y, -y
    east: [0.55, 0.75, 0.60]
    west: [0.80, 0.72, 0.50]
    north: [0.80, 0.55, 0.55]
    south: [0.55, 0.62, 0.85]
  room_stripe_m: 0.5             # vertical lines every 0.5 m on the room walls
  ceiling_color: [0.85, 0.85, 0.88]
  ceiling_tile_m: 0.6
  face_shade: {x: 0.92, y: 0.80, top: 1.0}   # fixed per-face-direction shading so box edges read

# The four study routes: start outside one entrance, T1 in front of a passage, T2 through it in the
# other half, T3 outside the diagonally opposite exit. Yaw in radians about +z.
# Mirror images of one another, so of equal steering-law difficulty.
routes:
  A:
    start: {x_m: -1.5, y_m: 0.7, yaw_rad: 0.0}
    goals:
      - {name: T1, x_m: -0.5125, y_m: 0.7, yaw_rad: -1.5708}
      - {name: T2, x_m: -0.5125, y_m: -0.7, yaw_rad: 0.0}
      - {name: T3, x_m: 1.45, y_m: -0.7, yaw_rad: 0.0}
  B:
    start: {x_m: -1.5, y_m: -0.7, yaw_rad: 0.0}
    goals:
      - {name: T1, x_m: -0.5125, y_m: -0.7, yaw_rad: 1.5708}
      - {name: T2, x_m: -0.5125, y_m: 0.7, yaw_rad: 0.0}
      - {name: T3, x_m: 1.45, y_m: 0.7, yaw_rad: 0.0}
  C:
    start: {x_m: 1.5, y_m: 0.7, yaw_rad: 3.14159}
    goals:
      - {name: T1, x_m: 0.5125, y_m: 0.7, yaw_rad: -1.5708}
      - {name: T2, x_m: 0.5125, y_m: -0.7, yaw_rad: 3.14159}
      - {name: T3, x_m: -1.45, y_m: -0.7, yaw_rad: 3.14159}
  D:
    start: {x_m: 1.5, y_m: -0.7, yaw_rad: 3.14159}
    goals:
      - {name: T1, x_m: 0.5125, y_m: -0.7, yaw_rad: 1.5708}
      - {name: T2, x_m: 0.5125, y_m: 0.7, yaw_rad: 3.14159}
      - {name: T3, x_m: -1.45, y_m: 0.7, yaw_rad: 3.14159}

goal_tolerance:
  position_m: 0.1
  yaw_rad: null                  # null: position only (the paper does not say)

splats:                          # the maze as a 3DGS scene (rf sim export-scene)
  density: {floor: 1.0, side: 2.0, top: 2.0, room: 0.5, ceiling: 0.25}   # relative Gaussians per m²
  thickness_m: 0.0015            # std-dev across the surface: flat discs
  spread: 0.6                    # in-plane std-dev as a fraction of the mean spacing
  opacity: 0.97
