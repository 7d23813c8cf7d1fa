# The paper's set-up with its stereo stream: a TurtleBot3 Burger with a ZED Mini on a Jetson, on
# ROS 2 Humble, reached through rosbridge. The robot sends only the rectified left/right colour
# images (JPEG, image_transport's `compressed`) and their camera_info; this server computes the
# depth (OpenCV StereoSGBM, rf.fusion.stereo) — the paper's answer to the uplink's cost. See the
# README, "Stereo mode". Here:  rf config copy turtlebot3_zedm_stereo.yaml robot.yaml, edit
# link.url and scene, then  rf serve --config robot.yaml
#
# On the robot (ZED ROS 2 wrapper 4.x, camera_model:=zedm): publish the pair at 640 x 360 and the
# rate fusion uses, and switch the wrapper's own depth off —
#   general.pub_downscale_factor: 2.0   general.pub_frame_rate: 15.0   depth.depth_mode: 'NONE'
# — a 640 x 360 JPEG pair is then ~0.11 MB at quality 90 (bench/results/stereo.json, the sim's
# maze): 13 Mbit/s at 15 Hz; 19 Mbit/s at image_transport's default quality 95.
link:
  type: rosbridge
  url: ws://turtlebot3.local:9090      # the robot's address; rosbridge's default port
  ros_version: auto
  cmd_vel_topic: /cmd_vel
  cmd_vel_type: auto                   # Humble: geometry_msgs/msg/Twist (asked from rosapi)
  twist_stamped: false                 # used only if rosapi cannot tell; true on Jazzy and later
  odom_topic: /odom
  battery_topic: /battery_state
  depth_topic: null                    # no depth image: the stereo pair below instead
  camera_info_topic: null
  color_topic: null
  stereo:
    left_topic: /zed/zed_node/left/image_rect_color/compressed
    right_topic: /zed/zed_node/right/image_rect_color/compressed
    left_info_topic: /zed/zed_node/left/camera_info
    right_info_topic: /zed/zed_node/right/camera_info
    pair_max_dt_ms: 1.0                # the ZED stamps both images of a grab alike
    throttle_ms: 0                     # rate set on the robot (pub_frame_rate): throttled topics would not pair
    matcher:
      scale: 1.0                       # the robot already sends 640 x 360; with HD720 images use 0.5
      min_depth_m: 0.2                 # nearest depth measured (112 disparities at 640 x 360)
      block_size: 5
      uniqueness_ratio: 10
      lr_max_diff_px: 1
      speckle_window_px: 100
      speckle_range_px: 2
      mode: sgbm_3way
      subpixel_iterations: 2           # Lucas-Kanade steps after SGBM (0: SGBM's own fit, pulled to whole pixels)
      subpixel_window_px: 9
      smooth_radius_px: 4              # edge-preserving smoothing of the disparity, ±4 px along rows then columns (0: off)
      smooth_tolerance_px: 0.5         # neighbours averaged while each ±k pair's mean is this close to the pixel
      min_support: 0.5                 # confidence: pixels whose window stops short (edges, hole rims) are left out; 0 keeps all
  # The camera mount (T_base_camera) comes from the robot's static TF: base_frame → the left
  # image's header.frame_id (zed_left_camera_optical_frame on 4.x).
  tf_static_topic: /tf_static
  base_frame: base_footprint
  compression: cbor                    # binary frames: the JPEGs travel as bytes, not base64
  reconnect_min_s: 0.25
  reconnect_max_s: 3.0
  map_to_odom_topic: null
  map_frame: map
  odom_frame: odom
robot:
  # Only if the robot publishes no TF for the camera: the paper's ZED Mini mount at the left sensor,
  # 31.5 mm left of the centre line (63 mm baseline).
  # camera_mount: {forward_m: 0.08, left_m: 0.0315, up_m: 0.16, pitch_down_rad: 0.0}
  start_pose: {x_m: 0.0, y_m: 0.0, yaw_rad: 0.0}
scene:
  path: /path/to/your/facility.ply
  T_world_scene: {scale: 1.0, rotation_wxyz: [1.0, 0.0, 0.0, 0.0], translation: [0.0, 0.0, 0.0]}
fusion:
  min_range_m: 0.2                     # the matcher's nearest depth
  max_range_m: 2.5                     # the paper's range; stereo error grows as depth² beyond
teleop:                                # the paper's study settings
  rate_hz: 30
  max_linear_mps: 0.05
  max_angular_rps: 0.5
server:
  host: 127.0.0.1
  port: 8000
  token: null                          # or env RF_TOKEN; required when host is not loopback
