# Reality Fusion default: the simulated TurtleBot3 Burger in the paper's study maze, served on
# loopback. `rf serve` with no --config (and `make run`) serves this; open http://127.0.0.1:8000/
link:
  type: sim
  maze: maze.yaml              # relative to this file
  route: A
  camera: {width: 1280, height: 720, rate_hz: 30.0}   # ZED Mini HD720 (the paper), ~85° x 54°
  odometry:                    # wheel odometry that drifts (the paper's limitation), for the localiser to correct
    linear_scale_error: 0.05
    angular_scale_error: 0.03
    yaw_drift_rps: 0.002
    linear_noise_m_per_sqrt_m: 0.005
    angular_noise_rad_per_sqrt_rad: 0.005
  # In the world but not in the splat scene: change highlighting shows them. Placed so every study
  # route stays passable and the four stay equivalent (mirror images): a chair in each passage
  # beside the routes' line, and a crate that moves from one corner of the room outside the maze
  # to the next, where no route goes (tests/test_sim_world.py drives every route after the move).
  extra_boxes:
    - {name: chair_west, min_xy: [-0.33, -0.15], max_xy: [-0.13, 0.15], height_m: 0.45, color: [0.55, 0.36, 0.22]}
    - {name: chair_east, min_xy: [0.13, -0.15], max_xy: [0.33, 0.15], height_m: 0.45, color: [0.55, 0.36, 0.22]}
    - {name: crate, min_xy: [1.3, -1.7], max_xy: [1.6, -1.5], height_m: 0.3, color: [0.85, 0.85, 0.80],
       move_at_s: 60.0, move_to_min_xy: [1.3, 1.5]}   # moved during the run: south-east corner to north-east
robot:
  camera_mount: {forward_m: 0.08, left_m: 0.0, up_m: 0.16, pitch_down_rad: 0.0}   # the paper's ZED Mini mount
  start_pose: {x_m: -1.5, y_m: 0.7, yaw_rad: 0.0}   # route A's start: where odom's origin sits in the world
scene:
  maze: {n_gaussians: 200000, seed: 0}   # the maze generated as 3DGS splats
fusion:
  min_range_m: 0.1
  max_range_m: 2.5
  voxel_size_m: 0.01
  max_points: 60000
localise:                      # register live depth to the splats: the map → odom correction (rf.localise)
  enabled: true
  changes: {enabled: true, threshold_m: 0.05}   # live points farther than this from the splats light up
teleop:                        # the paper's study settings
  rate_hz: 30
  max_linear_mps: 0.05
  max_angular_rps: 0.5
  ramp_linear_mps_per_tick: 0.005
  ramp_angular_rps_per_tick: 0.05
  dead_zone: 0.1
  watchdog_s: 0.3
viewer:                        # follow camera: rf.render FollowCameraConfig's defaults (shared with /api/v1/render)
  point_size_m: 0.012
server:
  host: 127.0.0.1
  port: 8000
  token: null                  # or env RF_TOKEN; required when host is not loopback
  allowed_hosts: []            # names besides loopback/IP/this machine's that browsers use to reach it
  allowed_origins: []          # other web origins that may drive (same origin is always allowed)
