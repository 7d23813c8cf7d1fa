"""One CSV row per trial (completed or aborted), appended as each trial ends.

`participant` and `trial_id` (participant-position) are the keys questionnaire sheets (NASA-TLX,
SART, SSQ, filled in on paper) join on.
"""

from __future__ import annotations

import csv
import pathlib

from pydantic import BaseModel, Field


class TrialResult(BaseModel):
    participant: str
    trial_id: str
    order_index: int = Field(description="1-based position of the trial in the participant's session")
    condition: str
    route: str
    status: str = Field(description="completed | aborted")
    practice: bool = Field(False, description="a practice run of the condition: never in the summary")
    redo: bool = Field(False, description="a repeat of a trial completed before (the summary takes the last)")
    abort_reason: str = ""
    start_time_utc: str
    end_time_utc: str
    task_time_s: float | None = Field(description="first goal shown → last goal reached, the link's clock "
                                      "(the robot's; the simulator's when simulated)")
    task_time_wall_s: float | None = Field(None, description="the same span on the server's wall clock")
    splits_s: list[float] = Field(default_factory=list, description="per goal: time since the previous one")
    collisions: int
    estops: int = Field(description="e-stops the driver pressed")
    estops_driveby: int = Field(0, description="e-stops from anyone else during the trial (logged as drive-by)")
    path_length_m: float = Field(description="distance driven by odometry (localiser corrections are not distance)")
    mean_speed_mps: float
    max_speed_mps: float
    recording: str


def columns(goals: int) -> list[str]:
    names = list(TrialResult.model_fields)
    i = names.index("splits_s")
    return names[:i] + [f"split_T{k + 1}_s" for k in range(goals)] + names[i + 1:]


def append_row(path: pathlib.Path, result: TrialResult, goals: int) -> None:
    """Append one row (with the header when the file is new)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists() or path.stat().st_size == 0
    row = result.model_dump()
    splits = row.pop("splits_s")
    for k in range(goals):
        row[f"split_T{k + 1}_s"] = f"{splits[k]:.3f}" if k < len(splits) else ""
    for key in ("task_time_s", "task_time_wall_s", "path_length_m", "mean_speed_mps", "max_speed_mps"):
        row[key] = "" if row[key] is None else f"{row[key]:.4f}"
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns(goals))
        if new:
            writer.writeheader()
        writer.writerow(row)
