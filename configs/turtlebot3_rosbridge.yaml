# The paper's set-up: a TurtleBot3 Burger with a ZED Mini on an NVIDIA Jetson (ZED SDK, ZED ROS 2
# wrapper 5.1+ built from source), ROS 2 Humble, reached through rosbridge. README, "Robot set-up A"
# is the checklist. Here:  rf config copy turtlebot3_rosbridge.yaml robot.yaml, edit link.url and
# scene, then  rf serve --config robot.yaml
# The camera stream fits a 20 Mbit/s Wi-Fi: the wrapper publishes 640x360 (general.pub_resolution
# CUSTOM, pub_downscale_factor 2.0), depth as compressedDepth PNG, colour as JPEG, at most 15 Hz
# (bench/results/uplink.json: ~16 Mbit/s at 15 Hz fused).
link:
  type: rosbridge
  url: ws://turtlebot3.local:9090      # the Jetson's address; rosbridge's default port
  ros_version: auto                    # learnt from /rosapi/topic_type; falls back to 2
  cmd_vel_topic: /cmd_vel
  cmd_vel_type: auto                   # Humble: geometry_msgs/msg/Twist (asked from rosapi)
  twist_stamped: false                 # used only if rosapi cannot tell; true on Jazzy and later
  odom_topic: /odom                    # nav_msgs/Odometry, odom -> base_footprint
  battery_topic: /battery_state
  # ZED ROS 2 wrapper (camera_model:=zedm), topic names of wrapper 5.1 and later. depth_registered
  # is 32FC1 metres (compressedDepth stores it as quantised inverse depth: ~0.4 mm at 2 m), or 16UC1
  # millimetres with depth.openni_depth_mode: true; both are understood. compressedDepth is PNG on
  # Humble, PNG or RVL on Jazzy (the format of each message says which).
  depth_topic: /zed/zed_node/depth/depth_registered/compressedDepth
  depth_transport: auto                # compressedDepth: the name ends in /compressedDepth
  camera_info_topic: /zed/zed_node/depth/camera_info
  color_topic:                         # JPEG (compressed_image_transport); drop /compressed for raw bgra8
    - /zed/zed_node/rgb/color/rect/image/compressed   # wrapper 5.1+
    - /zed/zed_node/rgb/image_rect_color/compressed   # wrapper 4.x and 5.0
  pointcloud_topic: null               # or /zed/zed_node/point_cloud/cloud_registered instead of depth
  # The camera mount (T_base_camera) comes from the robot's static TF: base_frame → the depth
  # image's header.frame_id (zed_left_camera_frame_optical on 5.x, zed_left_camera_optical_frame on
  # 4.x). Setting robot.camera_mount below overrides it.
  tf_static_topic: /tf_static
  base_frame: base_footprint
  compression: cbor                    # binary frames: ~8x less CPU than JSON/base64 (bench/results/rosbridge.json)
  throttle_ms: 60                      # 15 Hz from a 30 Hz camera (every 2nd frame; 60 < 66.7 ms absorbs jitter); 0 = all
  backpressure: true                   # frames queueing on the Wi-Fi raise the throttle (up to max_throttle_ms)
  max_throttle_ms: 2000
  pair_max_dt_ms: 50
  reconnect_min_s: 0.25
  reconnect_max_s: 3.0
  # The localiser's map -> odom correction for the robot's own TF tree (Nav2, RViz see the robot where
  # the operator does): set to /tf. Leave null while the robot runs a localiser of its own (AMCL).
  map_to_odom_topic: null
  map_frame: map
  odom_frame: odom
robot:
  # Only if the robot publishes no TF for the camera: the paper's ZED Mini mount, placed at the left
  # sensor (the depth image's frame), 31.5 mm left of the centre line (63 mm baseline).
  # camera_mount: {forward_m: 0.08, left_m: 0.0315, up_m: 0.16, pitch_down_rad: 0.0}
  start_pose: {x_m: 0.0, y_m: 0.0, yaw_rad: 0.0}   # where the robot starts (odom's origin) in the world
scene:
  # Your own facility: a 3DGS file (INRIA .ply, .splat or .spz) registered to the world.
  path: /path/to/your/facility.ply
  T_world_scene: {scale: 1.0, rotation_wxyz: [1.0, 0.0, 0.0, 0.0], translation: [0.0, 0.0, 0.0]}
fusion:
  max_range_m: 2.5                     # the ZED Mini's useful range indoors (the paper's)
  voxel_size_m: 0.01
teleop:                                # the paper's study settings
  rate_hz: 30
  max_linear_mps: 0.05
  max_angular_rps: 0.5
server:
  host: 127.0.0.1
  port: 8000
  token: null                          # or env RF_TOKEN; required when host is not loopback
