# Several robots in one world: three simulated TurtleBot3 Burgers in the paper's study maze, each
# with its own camera, link, lease and colour, served by one server on loopback:
#   rf serve --config configs/sim_fleet.yaml        (open http://127.0.0.1:8000/ and pick a robot)
# The robots bump into the walls and into each other (discs) and see each other in their depth
# cameras. Each camera runs at 640 x 360, 15 Hz: three of them fuse at their full rate on two cores
# (bench/bench_fleet.py); the single-robot sim_maze.yaml runs its one camera at 1280 x 720, 30 Hz.
# The first robot is the default: the single-robot routes (/api/v1/state, /api/v1/drive, ...) and
# a teleop socket without ?robot= drive it; /api/v1/robots/{name}/... drive any of them.
robots:
  - name: burger1
    colour: "#e6781e"          # orange (the view's own accent)
    link:
      type: sim
      maze: maze.yaml          # relative to this file
      route: A
      camera: {width: 640, height: 360, rate_hz: 15.0}
    camera_mount: {forward_m: 0.08, left_m: 0.0, up_m: 0.16, pitch_down_rad: 0.0}
    start_pose: {x_m: -1.5, y_m: 0.7, yaw_rad: 0.0}       # route A's start
  - name: burger2
    colour: "#2896e6"          # blue
    link:
      type: sim
      maze: maze.yaml
      route: C
      camera: {width: 640, height: 360, rate_hz: 15.0}
    camera_mount: {forward_m: 0.08, left_m: 0.0, up_m: 0.16, pitch_down_rad: 0.0}
    start_pose: {x_m: 1.5, y_m: 0.7, yaw_rad: 3.14159}    # route C's start, facing burger1 across the maze
  - name: burger3
    colour: "#3cbe5a"          # green
    link:
      type: sim
      maze: maze.yaml
      route: B
      camera: {width: 640, height: 360, rate_hz: 15.0}
    camera_mount: {forward_m: 0.08, left_m: 0.0, up_m: 0.16, pitch_down_rad: 0.0}
    start_pose: {x_m: -1.5, y_m: -0.7, yaw_rad: 0.0}      # route B's start
    teleop_caps: {max_linear_mps: 0.04}                    # this one slower (per-robot caps)
scene:
  maze: {n_gaussians: 200000, seed: 0}   # the maze generated as 3DGS splats, one scene for all robots
fusion:
  min_range_m: 0.1
  max_range_m: 2.5
  voxel_size_m: 0.01
  max_points: 40000
localise:
  enabled: true
  changes: {enabled: true, threshold_m: 0.05}
teleop:
  rate_hz: 30
  max_linear_mps: 0.05
  max_angular_rps: 0.5
  ramp_linear_mps_per_tick: 0.005
  ramp_angular_rps_per_tick: 0.05
  dead_zone: 0.1
  watchdog_s: 0.3
viewer:
  point_size_m: 0.012
server:
  host: 127.0.0.1
  port: 8000
  token: null
  allowed_hosts: []
  allowed_origins: []
