"""A recording's events and trajectory as CSV (spreadsheets, R, pandas)."""

from __future__ import annotations

import csv
import pathlib

from rf.frames import yaw_of
from rf.record import channels as ch
from rf.record.reader import Recording


def export_csv(recording: Recording, out_dir: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """Write `<stem>_events.csv` (stamp_s, kind, message) and `<stem>_trajectory.csv` (stamp_s,
    x_m, y_m, yaw_rad of base_link in the world; linear_mps, angular_rps measured) into `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = recording.path.stem
    events_path, trajectory_path = out_dir / f"{stem}_events.csv", out_dir / f"{stem}_trajectory.csv"
    T_world_odom = None
    with open(events_path, "w", newline="") as ef, open(trajectory_path, "w", newline="") as tf:
        events, trajectory = csv.writer(ef), csv.writer(tf)
        events.writerow(["stamp_s", "kind", "message"])
        trajectory.writerow(["stamp_s", "x_m", "y_m", "yaw_rad", "linear_mps", "angular_rps"])
        for topic, _, msg in recording.messages(topics=[ch.EVENTS, ch.ODOM, ch.TF]):
            if topic == ch.EVENTS:
                events.writerow([f"{msg.timestamp.ToNanoseconds() * 1e-9:.6f}", msg.name, msg.message])
            elif topic == ch.TF and T_world_odom is None:
                T_world_odom = ch.world_odom_of(msg)
            elif topic == ch.ODOM and T_world_odom is not None:
                odom = ch.odometry_of(msg)
                T = T_world_odom @ odom.T_odom_base
                x, y = T.translation()[:2]
                trajectory.writerow([f"{odom.stamp_s:.6f}", f"{x:.5f}", f"{y:.5f}", f"{yaw_of(T):.5f}",
                                     f"{odom.linear_mps:.5f}", f"{odom.angular_rps:.5f}"])
    return events_path, trajectory_path
