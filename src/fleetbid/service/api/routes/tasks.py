"""Task Handler routes: thin functions over :mod:`fleetbid.service.tasks`."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response, status

from fleetbid.service import tasks
from fleetbid.service.api.deps import FleetDep
from fleetbid.service.auth import OPERATOR_RULE, TASK_RATE_RULE, VIEWER_RULE, RobotSelf, act_for
from fleetbid.service.schemas import TaskAssign, TaskCreate, TaskDetail, TaskProgress, TaskPublic

router = APIRouter(prefix="/tasks", tags=["tasks"])


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=TaskPublic,
    dependencies=[OPERATOR_RULE, TASK_RATE_RULE],
)
def create_task(fleet: FleetDep, body: TaskCreate, response: Response) -> TaskPublic:
    """Create a task (201); a repeated client ``id`` with the same body returns it again (200)."""
    task, created = tasks.create_task(fleet, body)
    if not created:
        response.status_code = status.HTTP_200_OK
    return task


@router.get("", response_model=list[TaskPublic], dependencies=[VIEWER_RULE])
def list_tasks(
    fleet: FleetDep,
    status: Annotated[str | None, Query(description="queued, assigned, picked_up, …")] = None,
    robot: Annotated[str | None, Query(description="Tasks this robot holds or held.")] = None,
    limit: Annotated[int, Query(ge=1, le=10000)] = 1000,
    offset: Annotated[int, Query(ge=0, le=2**53)] = 0,  # a larger one overflowed the DB's int
) -> list[TaskPublic]:
    return tasks.list_tasks(fleet, status, robot, limit, offset)


@router.get("/{task_id}", response_model=TaskDetail, dependencies=[VIEWER_RULE])
def get_task(fleet: FleetDep, task_id: str) -> TaskDetail:
    """One task with its stored transitions and assignments."""
    return tasks.get_task(fleet, task_id)


@router.post("/{task_id}/cancel", response_model=TaskPublic, dependencies=[OPERATOR_RULE])
def cancel_task(fleet: FleetDep, task_id: str) -> TaskPublic:
    """Cancel a task that is not completed; the robot holding it is told to drop it."""
    return tasks.cancel_task(fleet, task_id)


@router.post("/{task_id}/assign", response_model=TaskPublic, dependencies=[OPERATOR_RULE])
def assign_task(fleet: FleetDep, task_id: str, body: TaskAssign) -> TaskPublic:
    """Assign a queued task to a given robot, beside the auction."""
    return tasks.assign_task(fleet, task_id, body.robot)


@router.post("/{task_id}/progress", response_model=TaskPublic)
def report_progress(
    fleet: FleetDep, principal: RobotSelf, task_id: str, body: TaskProgress
) -> TaskPublic:
    """A robot that talks REST reports pickup, completion or failure of a task it holds.
    An operator, or the robot's own token."""
    from fleetbid.service.errors import Conflict

    act_for(principal, body.robot)
    if not tasks.progress(fleet, body.robot, task_id, body.event, body.reason):
        raise Conflict(f"robot {body.robot!r} does not hold task {task_id!r}")
    return tasks.get_task(fleet, task_id)
