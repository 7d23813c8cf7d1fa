"""The embedded default robot: a simulated TurtleBot3 Burger with a ZED Mini–like RGB-D camera in
the Reality Fusion paper's user-study maze, also shown as a Gaussian-splat scene.

World frame: metres, z up, origin on the floor at the maze centre (configs/maze.yaml documents the
layout and how the paper's dimensions were read). The odom frame's origin is the robot's start pose
(`SimLink.T_world_odom`; the app config's `robot.start_pose` must name the same pose).

Modules, one concept each:
  maze        pydantic models of configs/maze.yaml (boxes, room, texture, routes, splat settings)
  geometry    exact geometry: surface table, distances, disc-vs-box clearance
  texture     the one procedural texture (surface, u, v → RGB) shared by splats and camera
  camera      analytic ray casting → depth (float32 metres, 0 = no reading) and RGB uint8
  maze_scene  `build_maze_scene(maze, n_gaussians=200_000, seed=0) -> GaussianScene`
  robot       differential drive with the board's limits, acceleration, wall contact
  world       `SimWorld`: everything on a simulated clock, stepped by `step(dt)` (deterministic)
  link        `SimLink(SimLinkConfig, T_base_camera)`: the `RobotLink` with its own threads
  config      `SimLinkConfig` (the app config's `link:` section with `type: sim`)
  driver      a scripted go-to-goal driver for the study routes
  cli         `rf sim export-scene | run | snapshot`

Camera speed (bench/bench_sim.py → bench/results/sim.json, 2-core dev machine, quiet run; more
under load): the level renderer is one numba kernel (rf.sim.level_kernel), 3.8 ms of one core per
1280x720 frame (target 15 ms), 1.0 ms per 640x360 frame; SimLink at 30 Hz uses 29% of one core at
720p, 10% at 360p. The kernel is compiled once per machine into numba's disk cache (~2 s) and
loaded in ~0.3 s when a `SimCamera` is built, so no frame waits for it. When a frame takes longer
than the period the camera runs at the rate it can, every frame stamped at its capture time. A
pitched or rolled camera, or one above the maze walls, uses the general numpy renderer: exact too,
17–25x slower.
"""
