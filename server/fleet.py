"""Several robots in one world: a `Runtime` per robot, one scene and one set of viewers for all.

```
robots: [a, b, ...] ─► Runtime a (link, pose buffer, fusion, localiser, arbiter + lease, goals)
                       Runtime b (...)                       each robot's own, nothing shared
                          │ clouds (per robot)
                          └─► FleetCloud ─► one combined cloud, each robot's points tinted its colour
                                               ─► the viser view, the live-points websocket, renders
the default robot's Runtime (the first) holds the scene, the viser view and the renderer; the
others read them from it.
```

A config with one robot (`link:`/`robot:`) is a fleet of one: its cloud goes to the viewers as it
is, untinted, exactly as before. The single-robot routes (`/api/v1/...`) drive the default robot;
`/api/v1/robots/{name}/...` any robot (`server.routes.robots`).
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from rf.config import AppConfig
from rf.fusion import LiveCloud
from rf.links.base import RobotLink, Topic
from rf.sim.bodies import SimBodies
from server.runtime import Runtime
from server.scene_source import make_link

TINT = 0.35  # how far each robot's live points are blended toward its colour: still readable as photos
STALE_CLOUD_S = 2.0  # a robot whose camera sent nothing for this long shows no points (not a frozen frame)


class UnknownRobot(KeyError):
    """No served robot has this name (the message names the ones served)."""

    def __str__(self) -> str:
        return self.args[0]


class FleetCloud:
    """The newest cloud of every robot, combined into one `LiveCloud` each time any robot's arrives.

    Thread-safe (fed from each robot's fusion worker). The combined cloud's camera (`T_world_camera`,
    which the view budget thins near-first around) is the default robot's, its stamp the newest
    frame's. Each robot's points are tinted toward its colour once, when its cloud arrives.
    """

    def __init__(self, robots: list[Runtime]) -> None:
        self._order = [r.name for r in robots]
        # colour' = (1 - TINT)·colour + TINT·robot's: the robot's share made once, the blend in float32
        # (a float64 blend of a 40k-point cloud took ~8x as long, on every arrival).
        self._tint = {r.name: (np.float32(1 - TINT), np.float32(TINT) * np.asarray(r.colour, np.float32))
                      for r in robots}
        self._latest: dict[str, tuple[float, LiveCloud]] = {}  # name → (monotonic arrival, tinted cloud)
        self._lock = threading.Lock()
        self.clouds: Topic[LiveCloud] = Topic("fleet.clouds")
        self.last: LiveCloud | None = None

    def add(self, name: str, cloud: LiveCloud) -> None:
        keep, share = self._tint[name]
        tinted = dataclasses.replace(cloud, colors=(cloud.colors * keep + share).astype(np.uint8))
        now_s = time.monotonic()
        with self._lock:
            self._latest[name] = (now_s, tinted)
            parts = [self._latest[n][1] for n in self._order
                     if n in self._latest and now_s - self._latest[n][0] <= STALE_CLOUD_S]
            combined = _concatenate(parts, camera_of=self._latest.get(self._order[0], (0, tinted))[1], newest=tinted)
            self.last = combined
        self.clouds.publish(combined)


def _concatenate(parts: list[LiveCloud], camera_of: LiveCloud, newest: LiveCloud) -> LiveCloud:
    masks = [p.new_mask if p.new_mask is not None else np.zeros(len(p), bool) for p in parts]
    dropped: dict[str, int] = {}
    for p in parts:
        for reason, n in p.dropped.items():
            dropped[reason] = dropped.get(reason, 0) + n
    return LiveCloud(
        points_world=np.concatenate([p.points_world for p in parts]),
        colors=np.concatenate([p.colors for p in parts]),
        age_frames=np.concatenate([p.age_frames for p in parts]),
        stamp_s=newest.stamp_s,
        processing_s=newest.processing_s,
        dropped=dropped,
        T_world_camera=camera_of.T_world_camera,
        new_mask=np.concatenate(masks) if any(p.new_mask is not None for p in parts) else None,
    )


class Fleet:
    """The served robots by name, the default (first) one holding the shared scene and viewers."""

    def __init__(self, robots: list[Runtime]) -> None:
        if not robots:
            raise ValueError("a fleet needs at least one robot")
        self.default = robots[0]
        self.robots: dict[str, Runtime] = {r.name: r for r in robots}
        self.combined: FleetCloud | None = None
        if len(robots) > 1:
            self.combined = FleetCloud(robots)
            self.default.view_clouds = self.combined.clouds  # what the viewers draw: every robot's
            self.default.view_last = lambda: self.combined.last
            for robot in robots:
                robot.clouds.subscribe(lambda cloud, name=robot.name: self.combined.add(name, cloud))
        for robot in robots[1:]:
            robot.view_clouds, robot.view_last = self.default.view_clouds, self.default.view_last
        for robot in robots:
            robot.fleet_peers = [r for r in robots if r is not robot]

    @classmethod
    def from_config(cls, config: AppConfig, link: RobotLink | None = None, with_viewer: bool = True) -> "Fleet":
        """A `Runtime` per robot of `config.fleet()`; `link` (tests) replaces the default robot's."""
        members = config.fleet()
        bodies = SimBodies() if len(members) > 1 else None  # simulated robots in one maze see and bump each other
        links = [link if i == 0 and link is not None
                 else make_link(m.config, m.config.robot.camera_mount.T_base_camera(), bodies, m.name, m.colour)
                 if m.config.link.type == "sim" else None for i, m in enumerate(members)]
        default = Runtime(members[0].config, links[0], with_viewer, name=members[0].name, colour=members[0].colour,
                          tinted=len(members) > 1)
        others = [Runtime(m.config, links[i + 1], name=m.name, colour=m.colour, host=default)
                  for i, m in enumerate(members[1:])]
        return cls([default, *others])

    def get(self, name: str) -> Runtime:
        try:
            return self.robots[name]
        except KeyError:
            raise UnknownRobot(f"no robot named {name!r} is served here; robots: {', '.join(self.robots)}") from None

    def __len__(self) -> int:
        return len(self.robots)

    def __iter__(self):
        return iter(self.robots.values())

    def load_scene(self) -> None:
        """The shared scene, read once by the default robot (the others take it in `start`)."""
        self.default.load_scene()

    def start(self) -> None:
        self.default.start()  # the scene, the viewer
        for robot in list(self.robots.values())[1:]:
            robot.start()

    def close(self) -> None:
        for robot in reversed(list(self.robots.values())):  # the default, holding the viewer, last
            robot.close()
