"""A recording's events and trajectory as CSV (spreadsheets, R, pandas)."""

from __future__ import annotations

import csv
import pathlib

import viser.transforms as vtf

from rf.frames import yaw_of
from rf.links.base import Odometry
from rf.record import channels as ch
from rf.record.reader import Recording

TRAJECTORY_COLUMNS = ["stamp_s", "x_m", "y_m", "yaw_rad", "odom_x_m", "odom_y_m", "odom_yaw_rad",
                      "linear_mps", "angular_rps"]


def export_csv(recording: Recording, out_dir: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """Write `<stem>_events.csv` (stamp_s, kind, message) and `<stem>_trajectory.csv` into `out_dir`.

    The trajectory has one row per odometry sample (the first included): base_link in the world
    as the operator saw it (`x_m, y_m, yaw_rad`: odometry placed by the localiser's map → odom in
    force then, from /tf), and by odometry alone (`odom_*`: the session's first map → odom, the
    configured start, times odometry); `linear_mps, angular_rps` measured.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = recording.path.stem
    events_path, trajectory_path = out_dir / f"{stem}_events.csv", out_dir / f"{stem}_trajectory.csv"
    T_start: vtf.SE3 | None = None  # the first map → odom: odometry alone
    T_now: vtf.SE3 | None = None  # the correction in force
    waiting: list[Odometry] = []  # samples before the first map → odom (none in files of this version)

    def row(odom: Odometry) -> list[str]:
        T, T_raw = T_now @ odom.T_odom_base, T_start @ odom.T_odom_base
        (x, y), (rx, ry) = T.translation()[:2], T_raw.translation()[:2]
        return [f"{odom.stamp_s:.6f}", f"{x:.5f}", f"{y:.5f}", f"{yaw_of(T):.5f}", f"{rx:.5f}", f"{ry:.5f}",
                f"{yaw_of(T_raw):.5f}", f"{odom.linear_mps:.5f}", f"{odom.angular_rps:.5f}"]

    with open(events_path, "w", newline="") as ef, open(trajectory_path, "w", newline="") as tf:
        events, trajectory = csv.writer(ef), csv.writer(tf)
        events.writerow(["stamp_s", "kind", "message"])
        trajectory.writerow(TRAJECTORY_COLUMNS)
        for topic, _, msg in recording.messages(topics=[ch.EVENTS, ch.ODOM, ch.TF]):
            if topic == ch.EVENTS:
                events.writerow([f"{msg.timestamp.ToNanoseconds() * 1e-9:.6f}", msg.name, msg.message])
            elif topic == ch.TF:
                T_world_odom = ch.world_odom_of(msg)
                if T_world_odom is not None:
                    T_now = T_world_odom
                    if T_start is None:
                        T_start = T_world_odom
                        trajectory.writerows(row(o) for o in waiting)
                        waiting = []
            elif topic == ch.ODOM:
                odom = ch.odometry_of(msg)
                if T_now is None:
                    waiting.append(odom)
                else:
                    trajectory.writerow(row(odom))
        if waiting:  # no map → odom at all: the world is odom
            T_start = T_now = vtf.SE3.identity()
            trajectory.writerows(row(o) for o in waiting)
    return events_path, trajectory_path
