# A TurtleBot3 Burger driven straight through its OpenCR board on USB (no ROS on the robot's side).
# This link drives and reads odometry and battery; it has no camera, so no live points.
#   rf config copy turtlebot3_opencr.yaml robot.yaml; rf serve --config robot.yaml
# The user running it needs the serial port: see README, "Driving a real TurtleBot3" (udev/dialout).
link:
  type: opencr
  port: /dev/ttyACM0                   # or a stable udev name, e.g. /dev/opencr
  baudrate: 1000000
  odometry_yaw: imu                    # heading from the board's IMU; "wheels" for encoders only
  read_hz: 20                          # state block (encoders, IMU, battery) reads per second
  heartbeat_ms: 100                    # the board stops the wheels 500 ms after the last beat
robot:
  start_pose: {x_m: 0.0, y_m: 0.0, yaw_rad: 0.0}   # where the robot starts (odom's origin) in the world
scene:
  # Your own facility: a 3DGS file (INRIA .ply, .splat or .spz) registered to the world.
  path: /path/to/your/facility.ply
  T_world_scene: {scale: 1.0, rotation_wxyz: [1.0, 0.0, 0.0, 0.0], translation: [0.0, 0.0, 0.0]}
teleop:
  rate_hz: 30
  max_linear_mps: 0.05
  max_angular_rps: 0.5
server:
  host: 127.0.0.1
  port: 8000
  token: null
