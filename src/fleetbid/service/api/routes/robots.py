"""AMR Handler routes: thin functions over :mod:`fleetbid.service.robots`."""

from __future__ import annotations

from fastapi import APIRouter, status

from fleetbid.service import auth, robots
from fleetbid.service.api.deps import FleetDep
from fleetbid.service.auth import ADMIN_RULE, OPERATOR_RULE, VIEWER_RULE, RobotSelf, act_for
from fleetbid.service.schemas import RobotCreate, RobotPublic, RobotState

router = APIRouter(prefix="/robots", tags=["robots"])


@router.get("", response_model=list[RobotPublic], dependencies=[VIEWER_RULE])
def list_robots(fleet: FleetDep, include_removed: bool = False) -> list[RobotPublic]:
    """The registry: position, status, held tasks, last seen."""
    return robots.list_robots(fleet, include_removed)


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=RobotPublic, dependencies=[ADMIN_RULE]
)
def add_robot(fleet: FleetDep, body: RobotCreate) -> RobotPublic:
    """Register a robot that cannot bid (the server bids for it) over REST."""
    return robots.register_rest(fleet, body)


@router.get("/{robot_id}", response_model=RobotPublic, dependencies=[VIEWER_RULE])
def get_robot(fleet: FleetDep, robot_id: str) -> RobotPublic:
    return robots.get_robot(fleet, robot_id)


@router.put("/{robot_id}/state", response_model=RobotPublic)
def report_state(
    fleet: FleetDep, principal: RobotSelf, robot_id: str, body: RobotState
) -> RobotPublic:
    """A REST robot's periodic report (position, battery, status); counts as a heartbeat.
    An operator, or the robot's own token."""
    act_for(principal, robot_id)
    return robots.report_rest(fleet, robot_id, body)


@router.delete("/{robot_id}", response_model=RobotPublic, dependencies=[ADMIN_RULE])
def remove_robot(fleet: FleetDep, robot_id: str) -> RobotPublic:
    """Remove a robot at run time; what it has not picked up goes back to the queue. Its
    robot tokens are revoked: it cannot register again with one issued before (an admin
    re-admits it with a new token)."""
    robots.get_robot(fleet, robot_id)  # 404 for an unknown robot, before revoking anything
    with fleet.writing() as s:  # revoked first: a failed removal leaves it locked out
        auth.revoke_robot_tokens(s, robot_id, fleet.now())
    fleet.auth.forget_robot(robot_id)  # after the commit: the brokers refuse it at once
    return robots.remove(fleet, robot_id)


@router.post("/{robot_id}/pause", response_model=RobotPublic, dependencies=[OPERATOR_RULE])
def pause_robot(fleet: FleetDep, robot_id: str) -> RobotPublic:
    return robots.set_paused(fleet, robot_id, True)


@router.post("/{robot_id}/resume", response_model=RobotPublic, dependencies=[OPERATOR_RULE])
def resume_robot(fleet: FleetDep, robot_id: str) -> RobotPublic:
    return robots.set_paused(fleet, robot_id, False)
