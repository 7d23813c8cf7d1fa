"""The viser side panel: the console's controls inside the 3D view.

Shared controls (e-stop for everyone; caps, layers, point size and e-stop reset only where no
token guards the server, since viser's GUI carries none) plus a camera-mode dropdown per client.
"""

from __future__ import annotations

import viser

from rf.robot import CommandRejected, TeleopArbiter
from server.viewer.view import LAYERS, Viewer


def build_shared_gui(server: viser.ViserServer, viewer: Viewer, arbiter: TeleopArbiter, open_admin: bool) -> None:
    estop = server.gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP, hint="latched emergency stop")
    estop.on_click(lambda _: arbiter.estop("viser panel e-stop"))
    if not open_admin:
        server.gui.add_markdown("_Limits, layers and e-stop reset need the token: use the console._")
        return
    reset = server.gui.add_button("Reset e-stop", icon=viser.Icon.REFRESH)
    reset.on_click(lambda _: arbiter.reset_estop())
    config = arbiter.config
    with server.gui.add_folder("Speed caps"):
        linear = server.gui.add_slider("linear m/s", 0.0, config.max_linear_mps, 0.005, arbiter.caps[0])
        angular = server.gui.add_slider("angular rad/s", 0.0, config.max_angular_rps, 0.05, arbiter.caps[1])

        def apply_caps(_) -> None:
            # viser does not hold a slider to its range: a client can send any number (NaN too).
            try:
                arbiter.set_caps(float(linear.value), float(angular.value))
            except (CommandRejected, TypeError, ValueError):  # refused: keep the caps, show them
                linear.value, angular.value = arbiter.caps

        linear.on_update(apply_caps)
        angular.on_update(apply_caps)
    with server.gui.add_folder("Layers"):
        for name in LAYERS:
            box = server.gui.add_checkbox(name, viewer.layers[name])
            box.on_update(lambda event, name=name: _apply_layer(viewer, name, event.target))
        size = server.gui.add_slider("point size m", 0.002, 0.05, 0.001, viewer.point_size_m)
        size.on_update(lambda _: _apply_point_size(viewer, size))


def _apply_layer(viewer: Viewer, name: str, box) -> None:
    if isinstance(box.value, bool):
        viewer.set_layer(name, box.value)
    else:  # not a checkbox value: show the layer's real state again
        box.value = viewer.layers[name]


def _apply_point_size(viewer: Viewer, slider) -> None:
    try:
        viewer.set_point_size(float(slider.value))
    except (TypeError, ValueError):  # NaN, inf, out of range: refused, the slider shows the size in force
        slider.value = viewer.point_size_m
