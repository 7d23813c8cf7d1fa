"""/api/v1/robots: the served robots, and each robot's own routes under /api/v1/robots/{robot}/.

`GET /api/v1/robots` lists them (name, colour, link state, lease holder, pose), the default robot
first. Every route of one robot (`server.routes.api.robot_router`: state, drive, stop, e-stop and
its reset, lease, caps, goals, localise reset) is served under /api/v1/robots/{robot}/ too, with
the same token and Origin rules as under /api/v1 (the middlewares guard every path; stop and e-stop
stay open, `server.auth.is_open_without_token`). An unknown robot is 404 naming the served ones.
The teleop websocket takes `?robot=NAME` (`server.routes.teleop_ws`).
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, Path, Request
from pydantic import BaseModel, Field

from server.fleet import Fleet
from server.models import Pose2D
from server.routes.api import robot_router, runtime_of_name

router = APIRouter(prefix="/api/v1", tags=["robots"])


class RobotSummary(BaseModel):
    name: str = Field(description="the robot's name in /api/v1/robots/{name}/... and the teleop socket's ?robot=")
    colour: tuple[int, int, int] = Field(description="its twin's and live points' colour, RGB 0..255")
    default: bool = Field(description="the robot the single-robot routes (/api/v1/state, /api/v1/drive, ...) drive")
    link_state: str
    lease_holder: str | None
    estop: bool
    pose_world: Pose2D | None


class RobotsResponse(BaseModel):
    robots: list[RobotSummary]


def summaries(fleet: Fleet) -> list[RobotSummary]:
    out = []
    for runtime in fleet:
        pose = runtime.pose_2d()
        arbiter = runtime.arbiter.state()
        out.append(RobotSummary(
            name=runtime.name, colour=runtime.colour, default=runtime is fleet.default,
            link_state=runtime.link.status.state.value, lease_holder=arbiter.lease_holder, estop=arbiter.estop,
            pose_world=Pose2D(x_m=pose[0], y_m=pose[1], yaw_rad=pose[2]) if pose else None,
        ))
    return out


@router.get("/robots", response_model=RobotsResponse)
def list_robots(request: Request) -> RobotsResponse:
    """Every robot this server drives, the default one first."""
    return RobotsResponse(robots=summaries(request.app.state.fleet))


def named_robot(request: Request, robot: str = Path(description="a robot's name, from GET /api/v1/robots")) -> None:
    """404 before anything else for a robot this server does not serve."""
    runtime_of_name(request, robot)


per_robot = APIRouter(prefix="/api/v1/robots/{robot}", dependencies=[Depends(named_robot)], tags=["robots"])
per_robot.include_router(robot_router)
