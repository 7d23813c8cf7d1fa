# A TurtleBot3 with a depth camera reached over ROS 2 on Zenoh: rmw_zenoh on the robot (Jazzy and
# later), or zenoh-bridge-ros2dds in front of a DDS robot (Humble). README, "ROS 2 over Zenoh", has
# the robot side and the two-site recipe (configs/zenoh/*.json5). Here:
#   rf config copy turtlebot3_zenoh.yaml robot.yaml, edit link and scene, then
#   RF_ZENOH_PASSWORD=... rf serve --config robot.yaml
link:
  type: zenoh
  mode: client                         # a client of the operator site's router (operator_site.json5)
  connect: [tcp/localhost:7447]        # or tls/robot.example.org:7443 with a tls: section
  key_scheme: ros2dds                  # zenoh-bridge-ros2dds names; rmw_zenoh: <domain>/<topic>/<type>/<hash>
  namespace: /tb3_0                    # the bridge's --namespace (or the robot's ROS namespace under rmw_zenoh)
  domain_id: 0                         # rmw_zenoh only: ROS_DOMAIN_ID
  ros_distro: humble                   # message definitions; jazzy for rmw_zenoh's type hashes
  cmd_vel_topic: /cmd_vel
  twist_stamped: false                 # true on Jazzy's TurtleBot3 (geometry_msgs/TwistStamped)
  odom_topic: /odom
  battery_topic: /battery_state
  # image_transport's compressed topics (sensor_msgs/CompressedImage), e.g. a RealSense:
  depth_topic: /camera/depth/image_rect_raw/compressedDepth    # PNG or RVL, 16UC1 or 32FC1
  camera_info_topic: /camera/depth/camera_info
  color_topic: /camera/color/image_raw/compressed              # JPEG
  tf_static_topic: /tf_static          # the camera mount from the robot's TF (robot.camera_mount overrides)
  base_frame: base_footprint
  # The robot is there while odometry is fresh and, when set, a liveliness token matching this key
  # is alive (rmw_zenoh: the /odom publisher's token, e.g. "@ros2_lv/0/*/*/*/MP/*/*/*/%tb3_0%odom/**").
  liveliness_key: null
  odom_timeout_s: 1.0
  command_timeout_ms: 500
  map_to_odom_topic: null              # /tf: publish the localiser's map -> odom to the robot's TF tree
  # Zenoh security, as the operator site's router asks (operator_site.json5): user/password, the
  # password from the environment. For a tls/ endpoint add e.g.
  #   tls: {root_ca_certificate: certs/ca.pem, connect_certificate: certs/server.pem, connect_private_key: certs/server_key.pem}
  auth: {user: operator, password_env: RF_ZENOH_PASSWORD}
robot:
  # Only if the robot publishes no TF for the camera (setting it overrides /tf_static):
  # camera_mount: {forward_m: 0.08, left_m: 0.0, up_m: 0.16, pitch_down_rad: 0.0}
  start_pose: {x_m: 0.0, y_m: 0.0, yaw_rad: 0.0}
scene:
  path: /path/to/your/facility.ply
  T_world_scene: {scale: 1.0, rotation_wxyz: [1.0, 0.0, 0.0, 0.0], translation: [0.0, 0.0, 0.0]}
fusion:
  max_range_m: 3.0
  voxel_size_m: 0.01
teleop:
  rate_hz: 30
  max_linear_mps: 0.1
  max_angular_rps: 0.8
server:
  host: 127.0.0.1
  port: 8000
  token: null
