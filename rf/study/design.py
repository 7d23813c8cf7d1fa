"""A study definition (YAML): conditions as named view/control settings, routes, participants.

```yaml
name: reality-fusion-paper
participants: 24
routes: [A, B, C, D]                  # route names the server's goals know (sim: configs/maze.yaml)
counterbalance: balanced_latin_square # order of conditions per participant
conditions:
  C1: {label: ..., layers: {splats: false, live: true, changes: false, twin: true, goals: true,
                           trail: false, grid: false}, camera: free, max_linear_mps: 0.05, max_angular_rps: 0.5}
results_dir: results/my-study        # optional; CSV and per-trial MCAP; relative to this file
```
Results go to `rf serve --results DIR` if given, else the file's `results_dir`, else
`./results/<name>` under the working directory; never inside the installed package.
"""

from __future__ import annotations

import pathlib
from typing import Literal

import pydantic
import yaml
from pydantic import BaseModel, ConfigDict, Field

from rf import config_files

LayerName = Literal["splats", "live", "changes", "twin", "goals", "trail", "grid"]
LAYER_NAMES: tuple[str, ...] = LayerName.__args__  # the 3D view's layers (server.viewer.view.LAYERS)


class StudyError(ValueError):
    """The study file is missing or invalid, or a study action is not possible now (the message says why)."""


class Condition(BaseModel):
    """What the operator sees and may do in one condition; the runner enforces it for the trial."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    label: str = Field(description="what the paper calls it")
    layers: dict[LayerName, bool] = Field(
        description="every layer of the view on or off (splats, live, changes, twin, goals, trail, grid): "
        "what the operator sees is the condition's, nothing left over from before")
    camera: Literal["follow", "free"] = Field(description="camera mode, locked for every view during the trial")
    max_linear_mps: float = Field(gt=0.0, le=1.0)
    max_angular_rps: float = Field(gt=0.0, le=5.0)

    @pydantic.model_validator(mode="after")
    def _every_layer(self) -> "Condition":
        missing = [name for name in LAYER_NAMES if name not in self.layers]
        if missing:
            raise ValueError(f"a condition says every layer; missing: {', '.join(missing)}")
        return self


class StudyDesign(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str = Field(min_length=1, max_length=100, pattern=r"^[\w.-]+$")
    participants: int = Field(ge=1, le=10_000)
    conditions: dict[str, Condition] = Field(min_length=1)
    routes: list[str] = Field(min_length=1)
    counterbalance: Literal["balanced_latin_square"] = "balanced_latin_square"
    results_dir: pathlib.Path | None = Field(None, description="relative: to the study file's folder; null: ./results/<name>")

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


def load_study(path: str | pathlib.Path, results_dir: str | pathlib.Path | None = None) -> StudyDesign:
    """Read and validate a study file. Results go to `results_dir` if given (`rf serve --results`),
    else the file's own (relative to its folder), else `./results/<name>` in the working directory;
    a folder inside the installed package is refused (an upgrade would take the data with it)."""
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
    if results_dir is not None:
        resolved = pathlib.Path(results_dir).resolve()
    elif design.results_dir is not None:
        resolved = (path.resolve().parent / design.results_dir).resolve()
    else:
        resolved = (pathlib.Path.cwd() / "results" / design.name).resolve()
    # rf/ and the shipped configs' folder (rf/configs/ in a wheel; configs/ of a checkout)
    for package in (pathlib.Path(__file__).resolve().parent.parent, config_files.config_dir().resolve()):
        if resolved == package or package in resolved.parents:
            raise StudyError(f"results would be written inside the installed package ({resolved}): "
                             "pass rf serve --results DIR or set results_dir outside it")
    return design.model_copy(update={"results_dir": resolved})
