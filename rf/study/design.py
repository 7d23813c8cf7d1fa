"""A study definition (YAML): conditions as named view/control settings, routes, participants.

```yaml
name: reality-fusion-paper
participants: 24
routes: [A, B, C, D]                  # route names the server's goals know (sim: configs/maze.yaml)
counterbalance: balanced_latin_square # order of conditions per participant
conditions:
  C1: {label: ..., layers: {splats: false, live: true}, camera: free, max_linear_mps: 0.05, max_angular_rps: 0.5}
results_dir: ../results/study_paper   # CSV and per-trial MCAP; relative to this file
```
"""

from __future__ import annotations

import pathlib
from typing import Literal

import pydantic
import yaml
from pydantic import BaseModel, ConfigDict, Field

LayerName = Literal["splats", "live", "twin", "goals", "trail", "grid"]


class StudyError(ValueError):
    """The study file is missing or invalid, or a study action is not possible now (the message says why)."""


class Condition(BaseModel):
    """What the operator sees and may do in one condition; the runner enforces it for the trial."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    label: str = Field(description="what the paper calls it")
    layers: dict[LayerName, bool] = Field(default_factory=dict, description="layers forced on/off (others untouched)")
    camera: Literal["follow", "free"] = Field(description="camera mode, locked for every view during the trial")
    max_linear_mps: float = Field(gt=0.0, le=1.0)
    max_angular_rps: float = Field(gt=0.0, le=5.0)


class StudyDesign(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str = Field(min_length=1, max_length=100, pattern=r"^[\w.-]+$")
    participants: int = Field(ge=1, le=10_000)
    conditions: dict[str, Condition] = Field(min_length=1)
    routes: list[str] = Field(min_length=1)
    counterbalance: Literal["balanced_latin_square"] = "balanced_latin_square"
    results_dir: pathlib.Path = pathlib.Path("results")

    @pydantic.model_validator(mode="after")
    def _enough_routes(self) -> "StudyDesign":
        if len(self.routes) < len(self.conditions):
            raise ValueError(
                f"each participant drives a different route per condition: {len(self.conditions)} conditions "
                f"need at least as many routes, not {len(self.routes)}"
            )
        if len(set(self.routes)) != len(self.routes):
            raise ValueError(f"routes must be distinct, not {self.routes}")
        return self


def load_study(path: str | pathlib.Path) -> StudyDesign:
    """Read and validate a study file; `results_dir` is resolved against the file's folder."""
    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise StudyError(f"cannot read study {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise StudyError(f"{path} is not valid YAML: {exc}") from None
    try:
        design = StudyDesign.model_validate(data)
    except pydantic.ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(top level)'}: {e['msg']}" for e in exc.errors())
        raise StudyError(f"{path} is not a valid study: {problems}") from None
    if not design.results_dir.is_absolute():
        design = design.model_copy(update={"results_dir": (path.resolve().parent / design.results_dir).resolve()})
    return design
