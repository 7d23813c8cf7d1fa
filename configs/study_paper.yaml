# The Reality Fusion paper's user study (§V): a within-subject design, 24 participants, three
# conditions in an order counterbalanced by a balanced Latin square, a different route of the maze
# per condition (routes A–D with goals T1–T3 in configs/maze.yaml), speed capped at 0.05 m/s and
# 0.5 rad/s. Serve with: rf serve --config configs/sim_maze.yaml --study configs/study_paper.yaml
name: reality-fusion-paper
participants: 24
counterbalance: balanced_latin_square
routes: [A, B, C, D]
conditions:
  C1:
    label: Exocentric stereo projection only    # live points only, free (third-person) view
    layers: {splats: false, live: true, twin: true, goals: true}
    camera: free
    max_linear_mps: 0.05
    max_angular_rps: 0.5
  C2:
    label: Exocentric reality fusion            # live points and the 3DGS model, free view
    layers: {splats: true, live: true, twin: true, goals: true}
    camera: free
    max_linear_mps: 0.05
    max_angular_rps: 0.5
  C3:
    label: Egocentric reality fusion            # live points and the 3DGS model, follow view (half twin)
    layers: {splats: true, live: true, twin: true, goals: true}
    camera: follow
    max_linear_mps: 0.05
    max_angular_rps: 0.5
results_dir: ../results/study_paper             # results.csv and one MCAP per trial
