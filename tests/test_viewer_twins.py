"""The 3D view's fleet twins: each robot's twin stands at its own pose, from its own first pose."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import viser.transforms as vtf

from rf.config import ViewerConfig
from rf.goals import GoalsConfig
from server.goals import GoalTracker
from server.threaded import free_port
from server.viewer.view import Viewer
from peers.viser_viewer import watch
from support import wait_for


def test_another_robots_twin_moves_before_the_default_robot_has_a_pose() -> None:
    """A fleet's second robot can report odometry first (the default robot's link still connecting):
    its twin must stand at its pose, not wait at the origin for the default robot's."""
    T_world_north = vtf.SE3.from_rotation_and_translation(vtf.SO3.from_z_radians(0.7), np.array([1.5, -2.0, 0.0]))
    viewer = Viewer(ViewerConfig(), "127.0.0.1", free_port(), lambda: None, GoalTracker(GoalsConfig()), (0.08, 0.0, 0.16), 0.01)
    viewer.start()
    try:
        viewer.add_robot("north", (240, 120, 0), lambda: T_world_north, (0.08, 0.0, 0.16))
        root = viewer._robots["north"].root
        deadline_s = time.monotonic() + 5.0
        while time.monotonic() < deadline_s and not np.allclose(root.position, [1.5, -2.0, 0.0]):
            time.sleep(0.05)
        assert np.allclose(root.position, [1.5, -2.0, 0.0]), root.position
        assert np.allclose(root.wxyz, T_world_north.rotation().wxyz)
    finally:
        viewer.close()


def test_camera_modes_set_from_several_threads_at_once_swap_the_twin_whole(recwarn) -> None:
    """The trial lock, the REST camera route and the view's own dropdown set a view's camera from
    different threads. Each swap of the twin (whole ↔ cut in half) removes the meshes shown and adds
    the others: two at once removed the same meshes twice (viser warns "already removed node") and
    left the view holding one swap's handles while the other's were drawn, or the twin of one call's
    mode under another's."""
    viewer = Viewer(ViewerConfig(), "127.0.0.1", free_port(), lambda: None, GoalTracker(GoalsConfig()), (0.08, 0.0, 0.16), 0.01)
    viewer.start()
    stuck: list[threading.Thread] = []
    shown = []  # the view as the threads left it
    try:
        async def flip_from_four_threads() -> None:
            await asyncio.to_thread(wait_for, lambda: viewer.clients(), 10.0, "the view connected")
            (client_id,) = viewer.clients()

            def flip(offset: int) -> None:
                for k in range(60):
                    viewer.set_camera_mode(client_id, "follow" if (k + offset) % 2 else "free")

            threads = [threading.Thread(target=flip, args=(i,), daemon=True) for i in range(4)]
            for thread in threads:
                thread.start()
            for thread in threads:
                await asyncio.to_thread(thread.join, 20.0)
            stuck.extend(t for t in threads if t.is_alive())
            shown.append(viewer.clients()[client_id])

        asyncio.run(watch(f"ws://127.0.0.1:{viewer.port}", 8.0, on_open=flip_from_four_threads, gate=viewer.relay_gate))
    finally:
        viewer.close()
    assert not stuck, "setting the camera mode hangs"
    removed_twice = sorted({str(w.message) for w in recwarn if "already removed node" in str(w.message)})
    assert not removed_twice, removed_twice
    (view,) = shown
    assert view.twin_cut == (view.mode == "follow"), "the view's mode and the twin it shows disagree"
