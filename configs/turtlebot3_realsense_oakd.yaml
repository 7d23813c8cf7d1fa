# A stock TurtleBot3 Burger (Raspberry Pi 4, ROS 2 Humble) with a RealSense D435/D455 or a Luxonis
# OAK-D on the Pi's USB 3 port, reached through rosbridge. README, "Robot set-up B" is the checklist.
# Here:  rf config copy turtlebot3_realsense_oakd.yaml robot.yaml, edit link.url and scene, then
#        rf serve --config robot.yaml
# The camera stream fits a 20 Mbit/s Wi-Fi: depth 640x360 as compressedDepth PNG (16UC1 mm; Humble
# has no RVL), colour 640x360 JPEG, at most 15 Hz (bench/results/uplink.json: ~16 Mbit/s).
link:
  type: rosbridge
  url: ws://turtlebot3.local:9090      # the Pi's address; rosbridge's default port
  ros_version: auto
  cmd_vel_topic: /cmd_vel
  cmd_vel_type: auto                   # Humble: geometry_msgs/msg/Twist; Jazzy: TwistStamped (asked from rosapi)
  twist_stamped: false
  odom_topic: /odom                    # nav_msgs/Odometry from turtlebot3_node, odom -> base_footprint
  battery_topic: /battery_state
  # Lists: the first topic the robot publishes (asked from rosapi) — RealSense (realsense2_camera
  # 4.x, rs_launch.py with align_depth.enable:=true), else OAK-D (depthai_ros_driver camera.launch.py,
  # depth aligned to the colour camera by default).
  depth_topic:
    - /camera/camera/aligned_depth_to_color/image_raw/compressedDepth
    - /oak/stereo/image_raw/compressedDepth
  depth_transport: auto
  camera_info_topic:
    - /camera/camera/aligned_depth_to_color/camera_info
    - /oak/stereo/camera_info
  color_topic:
    - /camera/camera/color/image_raw/compressed
    - /oak/rgb/image_raw/compressed
  pointcloud_topic: null
  # The mount comes from the robot's static TF (base_footprint → the depth image's frame): the
  # Burger's URDF has no camera, so the checklist adds a static_transform_publisher for it.
  tf_static_topic: /tf_static
  base_frame: base_footprint
  compression: cbor                    # binary frames (bench/results/rosbridge.json)
  throttle_ms: 60                      # 15 Hz from a 30 Hz camera (every 2nd frame; 60 ms < 66.7 leaves room for jitter)
  backpressure: true
  max_throttle_ms: 2000
  pair_max_dt_ms: 50
  reconnect_min_s: 0.25
  reconnect_max_s: 3.0
  map_to_odom_topic: null              # /tf to give Nav2/RViz the localiser's map -> odom (no AMCL running)
robot:
  # Only if the robot publishes no TF for the camera (x forward, y left, z up of base_footprint, m):
  # camera_mount: {forward_m: 0.05, left_m: 0.0, up_m: 0.17, pitch_down_rad: 0.0}
  start_pose: {x_m: 0.0, y_m: 0.0, yaw_rad: 0.0}
scene:
  path: /path/to/your/facility.ply     # your facility's 3DGS file (INRIA .ply, .splat or .spz)
  T_world_scene: {scale: 1.0, rotation_wxyz: [1.0, 0.0, 0.0, 0.0], translation: [0.0, 0.0, 0.0]}
fusion:
  max_range_m: 2.5
  voxel_size_m: 0.01
teleop:
  rate_hz: 30
  max_linear_mps: 0.05                 # the paper's study caps; the Burger does 0.22 m/s and 2.84 rad/s
  max_angular_rps: 0.5
server:
  host: 127.0.0.1
  port: 8000
  token: null                          # or env RF_TOKEN; required when host is not loopback
