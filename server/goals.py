"""Goal states of the study's routes: which route is active, which goal is next, what was reached.

A route is an ordered list of goal positions in the world (the paper's T1, T2, T3); the robot
reaches a goal when its base comes within `radius_m`. Thread-safe: the runtime updates it from the
odometry thread, the API reads and selects from the event loop.

Times are the link's clock (`link_clock`; odometry stamps: the simulator's time when simulated),
the robot's own time, with the wall time beside it (`*_wall_s`). Events are stamped with the wall
time they were made at and carry the link time as `stamp_link_s`.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from typing import Callable

from rf.goals import GoalsConfig
from rf.links.base import LinkEvent, Topic


class UnknownRoute(KeyError):
    """A route name that the config does not define."""


@dataclasses.dataclass(frozen=True)
class GoalStatus:
    routes: dict[str, list[tuple[float, float]]]
    active_route: str | None
    next_index: int | None  # index of the goal to reach next; None when finished or no route
    reached: int
    started_s: float | None  # link clock
    finished_s: float | None
    events: list[LinkEvent]
    started_wall_s: float | None = None
    finished_wall_s: float | None = None


class GoalTracker:
    def __init__(self, config: GoalsConfig, link_clock: Callable[[], float] = time.time) -> None:
        self.radius_m = config.radius_m
        self._link_clock = link_clock
        self._routes = {name: [(g.x_m, g.y_m) for g in goals] for name, goals in config.routes.items()}
        self._lock = threading.Lock()
        self._active: str | None = None
        self._next = 0
        self._started_s: float | None = None
        self._finished_s: float | None = None
        self._started_wall_s: float | None = None
        self._finished_wall_s: float | None = None
        self._events: collections.deque[LinkEvent] = collections.deque(maxlen=50)
        self.changed: Topic[GoalStatus] = Topic("goals.changed")

    def _emit(self, kind: str, message: str, stamp_link_s: float, **data: object) -> None:
        self._events.append(LinkEvent(time.time(), kind, message, {**data, "stamp_link_s": stamp_link_s}))

    def select(self, route: str | None) -> GoalStatus:
        """Start `route` from its first goal (None clears it)."""
        with self._lock:
            if route is not None and route not in self._routes:
                raise UnknownRoute(f"no route {route!r}; known: {sorted(self._routes)}")
            self._active, self._next = route, 0
            now_s = self._link_clock()
            self._started_s = now_s if route else None
            self._started_wall_s = time.time() if route else None
            self._finished_s = self._finished_wall_s = None
            if route:
                self._emit("route_started", f"route {route} started", now_s, route=route)
            status = self._status()
        self.changed.publish(status)
        return status

    def update(self, x_m: float, y_m: float, stamp_s: float | None = None) -> None:
        """Feed the base position (world) at `stamp_s` (link clock; None: now); emits an event per goal reached."""
        with self._lock:
            if self._active is None:
                return
            goals = self._routes[self._active]
            if self._next >= len(goals):
                return
            gx, gy = goals[self._next]
            if math.hypot(x_m - gx, y_m - gy) > self.radius_m:
                return
            t_s = self._link_clock() if stamp_s is None else stamp_s
            self._emit("goal_reached", f"goal T{self._next + 1} of {self._active} reached",
                       t_s, route=self._active, index=self._next)
            self._next += 1
            if self._next == len(goals):
                self._finished_s, self._finished_wall_s = t_s, time.time()
                elapsed_s = self._finished_s - (self._started_s if self._started_s is not None else t_s)
                wall_s = self._finished_wall_s - (self._started_wall_s or self._finished_wall_s)
                self._emit("route_finished", f"route {self._active} finished in {elapsed_s:.1f} s "
                           f"(wall {wall_s:.1f} s)", t_s, route=self._active, elapsed_s=elapsed_s, wall_s=wall_s)
            status = self._status()
        self.changed.publish(status)

    def _status(self) -> GoalStatus:
        goals = self._routes.get(self._active or "", [])
        return GoalStatus(
            routes={k: list(v) for k, v in self._routes.items()},
            active_route=self._active,
            next_index=self._next if self._active and self._next < len(goals) else None,
            reached=self._next if self._active else 0,
            started_s=self._started_s,
            finished_s=self._finished_s,
            events=list(self._events),
            started_wall_s=self._started_wall_s,
            finished_wall_s=self._finished_wall_s,
        )

    def status(self) -> GoalStatus:
        with self._lock:
            return self._status()


REACHED_RGB = (70, 190, 110)
NEXT_RGB = (40, 120, 255)  # the paper's blue goal-state indicator
AHEAD_RGB = (120, 130, 150)


def goal_markers(status: GoalStatus) -> tuple[tuple[float, float, tuple[int, int, int]], ...]:
    """The active route's goals as (x_m, y_m, rgb): reached green, next blue, the rest grey."""
    if status.active_route is None:
        return ()
    markers = []
    for i, (x, y) in enumerate(status.routes[status.active_route]):
        if status.next_index is None or i < status.next_index:
            color = REACHED_RGB
        elif i == status.next_index:
            color = NEXT_RGB
        else:
            color = AHEAD_RGB
        markers.append((x, y, color))
    return tuple(markers)
