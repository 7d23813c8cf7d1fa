"""Headless 3DGS rendering (CPU, or CUDA when torch sees one).

    rf.render.renderer   Renderer(scene).render(camera) → SplatImage (rgb, expected depth, alpha)
    rf.render.cameras    RenderCamera (from_pose, look_at, follow, from_inria), FollowCameraConfig
    rf.render.view       RenderInputs, render_view (splats + live points + twin), encode (PNG/JPEG)
    rf.render.projection EWA projection and culling; rf.render.rasterizer the tile compositor
    rf.render.sh         SH colour (degree 0..3); rf.render.points / twin: depth-tested overlays

Kept import-free so that `rf --help` does not pay for torch.
"""
