"""The config's `goals:` section: the study's routes as ordered goal positions in the world frame.

The model lives in the core (rf.config reads it); the server's GoalTracker (server.goals) follows
the robot along them.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field


class GoalPoint(BaseModel):
    """One goal: a position on the floor, world frame (metres)."""

    model_config = ConfigDict(extra="forbid")
    x_m: float = Field(ge=-1e4, le=1e4)
    y_m: float = Field(ge=-1e4, le=1e4)


class GoalsConfig(BaseModel):
    """`goals:` section: named routes of world goal positions."""

    model_config = ConfigDict(extra="forbid")
    radius_m: float = Field(0.12, gt=0.0, le=5.0, description="base within this of a goal reaches it")
    # A name, never "": the server's GoalTracker takes a falsy route for none (it would never time it).
    routes: dict[Annotated[str, Field(min_length=1)], list[GoalPoint]] = Field(default_factory=dict)
