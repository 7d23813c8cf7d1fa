r"""One CSV row per trial (completed or aborted), appended as each trial ends.

`participant` and `trial_id` (participant-position) are the keys questionnaire sheets (NASA-TLX,
SART, SSQ, filled in on paper) join on.

The file is opened in a spreadsheet, and some of its text comes from outside (an abort reason, a
route or condition name): a text cell that starts with `= + - @` is prefixed with `'` (OWASP's CSV
injection advice: the spreadsheet shows it as text instead of running it as a formula), and control
characters are escaped (`\r`, `\n`, `\t`, `\xNN`), so no cell fakes a row or sends escape codes
to a terminal. The file is the participants' data: owner-only (0600).
"""

from __future__ import annotations

import csv
import pathlib
import re

from pydantic import BaseModel, Field

from rf.private_files import open_private

FORMULA_START = ("=", "+", "-", "@")
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
_NAMED_ESCAPES = {"\r": "\\r", "\n": "\\n", "\t": "\\t"}


def neutralise_cell(text: str) -> str:
    """`text` as a spreadsheet shows it literally: control characters escaped, a formula quote-prefixed."""
    text = _CONTROL.sub(lambda m: _NAMED_ESCAPES.get(m.group(), f"\\x{ord(m.group()):02x}"), text)
    return "'" + text if text.startswith(FORMULA_START) else text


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
    row = {k: neutralise_cell(v) if isinstance(v, str) else v for k, v in result.model_dump().items()}
    splits = row.pop("splits_s")
    for k in range(goals):
        row[f"split_T{k + 1}_s"] = f"{splits[k]:.3f}" if k < len(splits) else ""
    for key in ("task_time_s", "task_time_wall_s", "path_length_m", "mean_speed_mps", "max_speed_mps"):
        row[key] = "" if row[key] is None else f"{row[key]:.4f}"
    with open_private(path, "a") as f:
        writer = csv.DictWriter(f, fieldnames=columns(goals))
        if new:
            writer.writeheader()
        writer.writerow(row)
