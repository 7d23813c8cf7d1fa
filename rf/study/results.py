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
    abort_reason: str = ""
    start_time_utc: str
    end_time_utc: str
    task_time_s: float | None = Field(description="first goal shown → last goal reached")
    splits_s: list[float] = Field(default_factory=list, description="per goal: time since the previous one")
    collisions: int
    estops: int
    path_length_m: float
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
    for key in ("task_time_s", "path_length_m", "mean_speed_mps", "max_speed_mps"):
        row[key] = "" if row[key] is None else f"{row[key]:.4f}"
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns(goals))
        if new:
            writer.writeheader()
        writer.writerow(row)
