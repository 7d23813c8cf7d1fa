"""The study maze as configuration: pydantic models of configs/maze.yaml, and its loader.

World frame (see configs/maze.yaml): metres, z up, origin on the floor at the maze centre. Every
solid is an axis-aligned box standing on the floor; the room is the inside of a larger box with a
floor at z = 0 and a ceiling at z = `room.height_m`.
"""

from __future__ import annotations

import math
import pathlib
from typing import Literal

import pydantic
import yaml

from rf import config_files

MAX_BOXES = 40  # (2 + 5 (boxes + 4 room walls)) surfaces x 128 texture codes must fit an int16


class SimConfigError(ValueError):
    """A simulator configuration (maze file, link section) is unusable; the message says why."""


class _Model(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid", frozen=True)


Rgb = tuple[float, float, float]


def _check_rgb(value: Rgb) -> Rgb:
    if not all(0.0 <= c <= 1.0 for c in value):
        raise ValueError(f"colour components must lie in [0, 1], got {value}")
    return value


class Pose2D(_Model):
    """A planar pose in the world frame."""

    x_m: float
    y_m: float
    yaw_rad: float = 0.0


class Goal(Pose2D):
    name: str


class Route(_Model):
    start: Pose2D
    goals: list[Goal] = pydantic.Field(min_length=1)


class Room(_Model):
    size_x_m: float = pydantic.Field(gt=0)
    size_y_m: float = pydantic.Field(gt=0)
    height_m: float = pydantic.Field(gt=0)
    wall_thickness_m: float = pydantic.Field(0.1, gt=0)


class Box(_Model):
    """A solid standing on the floor: x in [min_xy[0], max_xy[0]], y likewise, z in [0, height_m]."""

    name: str
    kind: Literal["wall", "obstacle", "room"]
    min_xy: tuple[float, float]
    max_xy: tuple[float, float]
    height_m: float = pydantic.Field(gt=0)
    color: Rgb

    @pydantic.model_validator(mode="after")
    def _ordered(self) -> "Box":
        if not (self.min_xy[0] < self.max_xy[0] and self.min_xy[1] < self.max_xy[1]):
            raise ValueError(f"box {self.name!r}: min_xy {self.min_xy} must be below max_xy {self.max_xy}")
        _check_rgb(self.color)
        return self


class FaceShade(_Model):
    x: float = pydantic.Field(0.92, gt=0, le=1)
    y: float = pydantic.Field(0.8, gt=0, le=1)
    top: float = pydantic.Field(1.0, gt=0, le=1)


class RoomColors(_Model):
    east: Rgb
    west: Rgb
    north: Rgb
    south: Rgb


class Texture(_Model):
    """Parameters of the procedural surface texture shared by the splats and the camera."""

    floor_color: Rgb
    floor_tile_m: float = pydantic.Field(gt=0)
    floor_checker_amp: float = pydantic.Field(ge=0, le=1)
    floor_tint_per_m: tuple[float, float]
    grid_line_m: float = pydantic.Field(gt=0)
    grid_line_amp: float = pydantic.Field(ge=0, le=1)
    wall_stripe_m: float = pydantic.Field(gt=0)
    wall_band_height_m: tuple[float, float]
    wall_checker_amp: float = pydantic.Field(ge=0, le=1)
    room_colors: RoomColors
    room_stripe_m: float = pydantic.Field(gt=0)
    ceiling_color: Rgb
    ceiling_tile_m: float = pydantic.Field(gt=0)
    face_shade: FaceShade = FaceShade()
    grain_amp: float = pydantic.Field(0.0, ge=0, le=0.5, description="brightness grain on every surface: ±amp")
    grain_cell_m: float = pydantic.Field(0.01, ge=0.002, le=0.5, description="fine grain cell; the coarse one is 4x")


class SplatDensity(_Model):
    """Relative Gaussians per m² of each kind of surface (the maze itself matters most)."""

    floor: float = pydantic.Field(1.0, ge=0)
    side: float = pydantic.Field(2.0, ge=0)
    top: float = pydantic.Field(2.0, ge=0)
    room: float = pydantic.Field(0.5, ge=0)
    ceiling: float = pydantic.Field(0.25, ge=0)


class Splats(_Model):
    """How the maze becomes a 3DGS scene (rf.sim.maze_scene)."""

    density: SplatDensity = SplatDensity()
    thickness_m: float = pydantic.Field(0.0015, gt=0, description="std-dev across the surface: flat discs")
    spread: float = pydantic.Field(0.6, gt=0, description="in-plane std-dev / mean spacing of the Gaussians")
    opacity: float = pydantic.Field(0.97, gt=0, lt=1)


class GoalTolerance(_Model):
    position_m: float = pydantic.Field(0.1, gt=0)
    yaw_rad: float | None = pydantic.Field(None, gt=0)


class MazeConfig(_Model):
    room: Room
    boxes: list[Box] = pydantic.Field(min_length=1)
    texture: Texture
    routes: dict[str, Route] = pydantic.Field(min_length=1)
    goal_tolerance: GoalTolerance = GoalTolerance()
    splats: Splats = Splats()

    @pydantic.model_validator(mode="after")
    def _inside_room(self) -> "MazeConfig":
        hx, hy = self.room.size_x_m / 2, self.room.size_y_m / 2
        for box in self.boxes:
            if box.kind == "room":
                raise ValueError(f"box {box.name!r}: kind 'room' is reserved for the generated room walls")
            if box.min_xy[0] < -hx or box.max_xy[0] > hx or box.min_xy[1] < -hy or box.max_xy[1] > hy:
                raise ValueError(f"box {box.name!r} reaches outside the {2 * hx} x {2 * hy} m room")
            if box.height_m > self.room.height_m:
                raise ValueError(f"box {box.name!r} is taller than the room ({self.room.height_m} m)")
        if len(self.boxes) > MAX_BOXES:
            raise ValueError(f"{len(self.boxes)} boxes: at most {MAX_BOXES} (the texture's int16 codes)")
        names = [b.name for b in self.boxes]
        if len(set(names)) != len(names):
            raise ValueError("box names must be unique")
        for name, route in self.routes.items():
            for pose in [route.start, *route.goals]:
                if abs(pose.x_m) >= hx or abs(pose.y_m) >= hy or not math.isfinite(pose.yaw_rad):
                    raise ValueError(f"route {name!r}: pose {pose} lies outside the room")
        return self

    def room_boxes(self) -> list[Box]:
        """The room's four walls as boxes just outside the room volume (east, west, north, south)."""
        hx, hy, t, h = self.room.size_x_m / 2, self.room.size_y_m / 2, self.room.wall_thickness_m, self.room.height_m
        c = self.texture.room_colors
        return [
            Box(name="room_east", kind="room", min_xy=(hx, -hy - t), max_xy=(hx + t, hy + t), height_m=h, color=c.east),
            Box(name="room_west", kind="room", min_xy=(-hx - t, -hy - t), max_xy=(-hx, hy + t), height_m=h, color=c.west),
            Box(name="room_north", kind="room", min_xy=(-hx, hy), max_xy=(hx, hy + t), height_m=h, color=c.north),
            Box(name="room_south", kind="room", min_xy=(-hx, -hy - t), max_xy=(hx, -hy), height_m=h, color=c.south),
        ]

    def all_boxes(self) -> list[Box]:
        """Maze boxes first (in file order), then the four room walls."""
        return [*self.boxes, *self.room_boxes()]


def load_maze(path: str | pathlib.Path | None = None) -> MazeConfig:
    """Read and validate a maze file (default: the shipped configs/maze.yaml)."""
    path = pathlib.Path(path) if path is not None else config_files.packaged(config_files.DEFAULT_MAZE)
    try:
        raw = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise SimConfigError(f"cannot read maze file {path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise SimConfigError(f"maze file {path} is not valid YAML: {exc}") from exc
    try:
        return MazeConfig.model_validate(raw)
    except pydantic.ValidationError as exc:
        raise SimConfigError(f"maze file {path} is invalid: {describe_validation_error(exc)}") from exc


def describe_validation_error(exc: pydantic.ValidationError) -> str:
    """Pydantic's errors on one line: `where: what; where: what`."""
    return "; ".join(f"{'.'.join(str(p) for p in e['loc']) or '(top)'}: {e['msg']}" for e in exc.errors())
