# The Reality Fusion paper's user study (§V): a within-subject design, 24 participants, three
# conditions in an order counterbalanced by a balanced Latin square, a different route of the maze
# per condition (routes A–D with goals T1–T3 in configs/maze.yaml), speed capped at 0.05 m/s and
# 0.5 rad/s. Serve with: rf serve --config configs/sim_maze.yaml --study configs/study_paper.yaml
name: reality-fusion-paper
participants: 24
counterbalance: balanced_latin_square
routes: [A, B, C, D]
# Every condition says every layer. `changes` (live points the splat map does not explain, lit up)
# is derived from the map and is no part of the paper's system: off everywhere, so C1 is exactly
# "live points only". Trail and grid are not in the paper either. The twin and the goal
# indicator are shown in all three.
conditions:
  C1:
    label: Exocentric stereo projection only    # live points only, free (third-person) view
    layers: {splats: false, live: true, changes: false, twin: true, goals: true, trail: false, grid: false}
    camera: free
    max_linear_mps: 0.05
    max_angular_rps: 0.5
  C2:
    label: Exocentric reality fusion            # live points and the 3DGS model, free view
    layers: {splats: true, live: true, changes: false, twin: true, goals: true, trail: false, grid: false}
    camera: free
    max_linear_mps: 0.05
    max_angular_rps: 0.5
  C3:
    label: Egocentric reality fusion            # live points and the 3DGS model, follow view (half twin)
    layers: {splats: true, live: true, changes: false, twin: true, goals: true, trail: false, grid: false}
    camera: follow
    max_linear_mps: 0.05
    max_angular_rps: 0.5
# No results_dir: results.csv and one MCAP per trial go to `rf serve --results DIR`, else to
# ./results/reality-fusion-paper in the working directory (never inside the installed package).
