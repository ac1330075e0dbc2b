"""Task Handler: transport tasks in, their lifecycle, updates from robots (SPEC §9).

Lifecycle ``queued → assigned → picked_up → completed``, or ``cancelled`` / ``failed``; a held
task can also go back to ``queued`` when its robot goes offline before pickup. Every
transition is one :class:`Event` row with its time and cause; the holder is the one
``task.robot_id`` column, so a task is never held by two robots.

The robots are told (``assign``, ``cancel``) through :meth:`Fleet.send` inside the write
transaction; :meth:`Fleet.writing` sends those commands only after the commit and drops them on
a rollback, so no robot hears of an award the database does not hold.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any, cast

from sqlalchemy import Table, bindparam, func, insert, select, update
from sqlalchemy.orm import Session

from fleetbid.contracts import protocol
from fleetbid.service.db.models import (
    AMR,
    ASSIGNED,
    CANCELLED,
    COMPLETED,
    FAILED,
    HELD_STATES,
    PICKED_UP,
    QUEUED,
    REMOVED,
    TASK_STATES,
    Assignment,
    Basket,
    Event,
    Part,
    Task,
)
from fleetbid.service.errors import Conflict, Invalid, NotFound
from fleetbid.service.fleet import Fleet
from fleetbid.service.floorplan import Place
from fleetbid.service.schemas import (
    AssignmentPublic,
    BasketPublic,
    PartPublic,
    TaskCreate,
    TaskDetail,
    TaskEventPublic,
    TaskPublic,
    TaskSteps,
)

ALLOWED: dict[str, tuple[str, ...]] = {
    QUEUED: (ASSIGNED, CANCELLED, FAILED),
    ASSIGNED: (PICKED_UP, QUEUED, CANCELLED, FAILED),
    PICKED_UP: (COMPLETED, CANCELLED, FAILED),
    COMPLETED: (),
    CANCELLED: (),
    FAILED: (),
}


def iso(ts: float | None) -> datetime | None:
    return None if ts is None else datetime.fromtimestamp(ts, tz=UTC)


def log_event(
    s: Session,
    at: float,
    kind: str,
    cause: str,
    *,
    task: str | None = None,
    robot: str | None = None,
    from_status: str | None = None,
    to_status: str | None = None,
    detail: dict[str, object] | None = None,
) -> None:
    s.add(
        Event(
            at=at,
            kind=kind,
            task_id=task,
            robot_id=robot,
            from_status=from_status,
            to_status=to_status,
            cause=cause[:255],
            detail=None if detail is None else json.dumps(detail),
        )
    )


def transition(
    s: Session, task: Task, to: str, at: float, cause: str, robot: str | None = None
) -> None:
    """Move ``task`` to state ``to`` and store the transition; ``Conflict`` if not allowed."""
    if to not in ALLOWED[task.status]:
        raise Conflict(f"task {task.id} is {task.status}; it cannot become {to}")
    log_event(
        s,
        at,
        "task",
        cause,
        task=task.id,
        robot=robot if robot is not None else task.robot_id,
        from_status=task.status,
        to_status=to,
    )
    task.status = to


# ----------------------------------------------------------------------------- views


def task_info(fleet: Fleet, task: Task) -> protocol.TaskInfo:
    status = task.status if task.status in (QUEUED, ASSIGNED, PICKED_UP) else QUEUED
    extra = {}
    if task.start_node is not None:  # on a layout: the nodes, and cells that are never < 0
        extra = {"start_node": task.start_node, "end_node": task.end_node}
    return protocol.TaskInfo(
        id=task.id,
        start=(max(task.start_x, 0), max(task.start_y, 0)),
        end=(max(task.end_x, 0), max(task.end_y, 0)),
        ability=task.ability,
        deadline=round(fleet.steps(task.deadline)),
        create=int(fleet.steps(task.create_at)),
        status=status,  # type: ignore[arg-type]
        **extra,
    )


def _steps(fleet: Fleet, ts: float | None) -> float | None:
    return None if ts is None else fleet.steps(ts)


def to_public(fleet: Fleet, s: Session, task: Task) -> TaskPublic:
    basket = None
    if task.basket_id is not None:
        b = s.get(Basket, task.basket_id)
        if b is not None:
            parts = s.scalars(select(Part).where(Part.basket_id == b.id).order_by(Part.id))
            basket = BasketPublic(
                id=b.id,
                label=b.label,
                location=(b.x, b.y),
                parts=[PartPublic(name=p.name, quantity=p.quantity) for p in parts],
            )
    return TaskPublic(
        id=task.id,
        status=task.status,
        start=(task.start_x, task.start_y),
        end=(task.end_x, task.end_y),
        start_station=task.start_station,
        end_station=task.end_station,
        **_nodes(fleet, task),
        ability=task.ability,
        robot=task.robot_id,
        deadline=iso(task.deadline),  # type: ignore[arg-type]
        created=iso(task.create_at),  # type: ignore[arg-type]
        assigned=iso(task.assign_at),
        picked_up=iso(task.pickup_at),
        completed=iso(task.complete_at),
        ended=iso(task.ended_at),
        steps=TaskSteps(
            create=fleet.steps(task.create_at),
            deadline=fleet.steps(task.deadline),
            assign=_steps(fleet, task.assign_at),
            pickup=_steps(fleet, task.pickup_at),
            complete=_steps(fleet, task.complete_at),
        ),
        basket=basket,
    )


def _nodes(fleet: Fleet, task: Task) -> dict[str, Any]:
    """A task's nodes on a layout and their coordinates [m] (the stored, rounded ones when the
    node is no longer on the layout); nothing on the grid."""
    if task.start_node is None:
        return {}
    out: dict[str, Any] = {"start_node": task.start_node, "end_node": task.end_node}
    for prefix, node_id in (("start", task.start_node), ("end", task.end_node)):
        place = fleet.plan.node_place(node_id) if node_id is not None else None
        xy = place.xy if place is not None else None
        out[f"{prefix}_xy"] = xy or (
            float(getattr(task, f"{prefix}_x")),
            float(getattr(task, f"{prefix}_y")),
        )
    return out


def _get(s: Session, task_id: str) -> Task:
    task = s.scalar(select(Task).where(Task.id == task_id))
    if task is None:
        raise NotFound(f"no task {task_id!r}")
    return task


def get_task(fleet: Fleet, task_id: str) -> TaskDetail:
    with fleet.session() as s:
        task = _get(s, task_id)
        events = s.scalars(
            select(Event).where(Event.task_id == task_id).order_by(Event.at, Event.id)
        ).all()
        assignments = s.scalars(
            select(Assignment).where(Assignment.task_id == task_id).order_by(Assignment.id)
        ).all()
        public = to_public(fleet, s, task)
        return TaskDetail(
            **public.model_dump(),
            events=[
                TaskEventPublic(
                    at=iso(e.at),  # type: ignore[arg-type]
                    kind=e.kind,
                    from_status=e.from_status,
                    to_status=e.to_status,
                    robot=e.robot_id,
                    cause=e.cause,
                )
                for e in events
            ],
            assignments=[
                AssignmentPublic(
                    robot=a.robot_id,
                    round=a.round_id,
                    cause=a.cause,
                    at=iso(a.at),  # type: ignore[arg-type]
                    ended=iso(a.ended_at),
                    outcome=a.outcome,
                )
                for a in assignments
            ],
        )


def list_tasks(
    fleet: Fleet, status: str | None, robot: str | None, limit: int, offset: int
) -> list[TaskPublic]:
    if status is not None and status not in TASK_STATES:
        raise Invalid("status", f"unknown status {status!r} (known: {', '.join(TASK_STATES)})")
    with fleet.session() as s:
        q = select(Task)
        if status is not None:
            q = q.where(Task.status == status)
        if robot is not None:
            q = q.where(Task.robot_id == robot)
        q = q.order_by(Task.create_at, Task.seq).limit(limit).offset(offset)
        return [to_public(fleet, s, t) for t in s.scalars(q)]


def held_tasks(s: Session, robot_id: str) -> Sequence[Task]:
    """The tasks a robot holds, in the order it will serve them."""
    return s.scalars(
        select(Task)
        .where(Task.robot_id == robot_id, Task.status.in_(HELD_STATES))
        .order_by(Task.hold_order, Task.seq)
    ).all()


# ----------------------------------------------------------------------------- create


_LATEST = datetime(9999, 1, 1, tzinfo=UTC).timestamp()


def _deadline(fleet: Fleet, body: TaskCreate, now: float, start: Place, end: Place) -> float:
    if body.deadline is None:
        travel = fleet.plan.travel(start, end)  # Manhattan on the grid
        return now + (travel + fleet.settings.default_slack) * fleet.step_s
    if isinstance(body.deadline, datetime):
        dl = body.deadline if body.deadline.tzinfo else body.deadline.replace(tzinfo=UTC)
        ts = dl.timestamp()
    else:
        ts = fleet.at_step(body.deadline)
    if ts > _LATEST:  # later ones cannot be shown as ISO times (a 500 before: issue 8)
        raise Invalid("deadline", f"is after {iso(_LATEST).isoformat()}")  # type: ignore[union-attr]
    if ts < now:
        raise Invalid(
            "deadline",
            f"is in the past (now is step {fleet.steps(now):.1f} of the service clock, "
            f"{iso(now).isoformat()})",  # type: ignore[union-attr]
        )
    return ts


def _canonical(body: TaskCreate) -> str:
    return json.dumps(body.model_dump(mode="json", exclude={"id"}), sort_keys=True)


def create_task(fleet: Fleet, body: TaskCreate) -> tuple[TaskPublic, bool]:
    """Validate and store a task; ``(task, created)``. A repeated client id returns the stored
    task (``created`` False) if the request is the same, else ``Conflict``."""
    plan = fleet.plan
    try:
        here = plan.resolve(body.start)
    except ValueError as exc:
        raise Invalid("start", str(exc)) from None
    try:
        there = plan.resolve(body.end)
    except ValueError as exc:
        raise Invalid("end", str(exc)) from None
    start, start_station, end, end_station = here.cell, here.station, there.cell, there.station
    if here.node is not None:
        if here.node == there.node:
            raise Invalid("end", f"is the start's node {here.node_id!r}")
        try:
            plan.check_pair(here, there)
        except ValueError as exc:
            raise Invalid("end", f"{exc} on layout {plan.map_id!r}") from None
    elif start == end:
        raise Invalid("end", f"equals start [{start[0]}, {start[1]}]")
    request = _canonical(body)
    with fleet.writing() as s:
        if body.id is not None:
            old = s.scalar(select(Task).where(Task.id == body.id))
            if old is not None:
                if old.request != request:
                    raise Conflict(f"task id {body.id!r} exists with a different request")
                return to_public(fleet, s, old), False
        top = s.scalar(select(func.max(AMR.ability)).where(AMR.status != REMOVED))
        if top is None or body.ability > top:
            have = "no robot is registered" if top is None else f"the highest is {top}"
            raise Invalid("ability", f"no registered robot has ability >= {body.ability} ({have})")
        now = fleet.now()
        deadline = _deadline(fleet, body, now, here, there)
        robot = None
        if body.robot is not None:
            robot = _assignable_robot(s, body.robot, body.ability, "robot")
        basket_id = None
        if body.basket is not None:
            basket = Basket(label=body.basket.label, x=start[0], y=start[1])
            s.add(basket)
            s.flush()
            basket_id = basket.id
            for p in body.basket.parts:
                s.add(Part(basket_id=basket.id, name=p.name, quantity=p.quantity))
        task = Task(
            id=body.id or uuid.uuid4().hex[:16],
            start_x=start[0],
            start_y=start[1],
            end_x=end[0],
            end_y=end[1],
            start_station=start_station,
            end_station=end_station,
            start_node=here.node_id,
            end_node=there.node_id,
            ability=body.ability,
            deadline=deadline,
            create_at=now,
            status=QUEUED,
            basket_id=basket_id,
            request=request,
        )
        s.add(task)
        log_event(s, now, "task", "created", task=task.id, to_status=QUEUED)
        if robot is not None:
            award(fleet, s, task, robot, now, cause="operator", round_id=None)
        s.flush()
        return to_public(fleet, s, task), True


# ----------------------------------------------------------------------------- holding


def _assignable_robot(s: Session, robot_id: str, ability: int, field: str) -> AMR:
    robot = s.scalar(select(AMR).where(AMR.id == robot_id))
    if robot is None or robot.status == REMOVED:
        raise Invalid(field, f"no registered robot {robot_id!r}")
    if robot.ability < ability:
        raise Invalid(field, f"robot {robot_id!r} has ability {robot.ability} < {ability}")
    return robot


def award(
    fleet: Fleet, s: Session, task: Task, robot: AMR, now: float, cause: str, round_id: int | None
) -> None:
    """Give ``task`` to ``robot`` (tail of its queue), store it and tell the robot (once the
    transaction has committed)."""
    last = s.scalar(select(func.max(Task.hold_order)).where(Task.robot_id == robot.id))
    transition(
        s,
        task,
        ASSIGNED,
        now,
        cause if cause != "auction" else f"auction round {round_id}",
        robot.id,
    )
    task.robot_id = robot.id
    task.assign_at = now
    task.hold_order = (last or 0) + 1
    s.add(Assignment(task_id=task.id, robot_id=robot.id, round_id=round_id, cause=cause, at=now))
    fleet.send(robot.id, protocol.Assign(task=task_info(fleet, task)))


def award_many(
    fleet: Fleet,
    s: Session,
    awards: list[tuple[protocol.TaskInfo, str, int]],
    now: float,
    round_id: int,
) -> None:
    """The awards of one auction round in a few statements: ``(task, robot, hold order)``.

    The caller holds the write lock and has read the tasks as queued in this transaction."""
    if not awards:
        return
    table = cast(Table, Task.__table__)
    s.execute(
        update(table)
        .where(table.c.id == bindparam("b_id"), table.c.status == QUEUED)
        .values(
            status=ASSIGNED,
            robot_id=bindparam("b_robot"),
            assign_at=now,
            hold_order=bindparam("b_order"),
        ),
        [{"b_id": t.id, "b_robot": r, "b_order": o} for t, r, o in awards],
    )
    cause = f"auction round {round_id}"
    s.execute(
        insert(cast(Table, Event.__table__)),
        [
            {
                "at": now,
                "kind": "task",
                "task_id": t.id,
                "robot_id": r,
                "from_status": QUEUED,
                "to_status": ASSIGNED,
                "cause": cause,
                "detail": None,
            }
            for t, r, _ in awards
        ],
    )
    s.execute(
        insert(cast(Table, Assignment.__table__)),
        [
            {"task_id": t.id, "robot_id": r, "round_id": round_id, "cause": "auction", "at": now}
            for t, r, _ in awards
        ],
    )
    for t, r, _ in awards:
        fleet.send(r, protocol.Assign(task=t.model_copy(update={"status": ASSIGNED})))


def _end_assignment(s: Session, task: Task, now: float, outcome: str) -> None:
    a = s.scalar(
        select(Assignment)
        .where(Assignment.task_id == task.id, Assignment.ended_at.is_(None))
        .order_by(Assignment.id.desc())
    )
    if a is not None:
        a.ended_at = now
        a.outcome = outcome


def assign_task(fleet: Fleet, task_id: str, robot_id: str) -> TaskPublic:
    """Operator's assignment of a queued task to a given robot, beside the auction."""
    with fleet.writing() as s:
        task = _get(s, task_id)
        if task.status != QUEUED:
            raise Conflict(f"task {task_id} is {task.status}; only a queued task can be assigned")
        robot = _assignable_robot(s, robot_id, task.ability, "robot")
        award(fleet, s, task, robot, fleet.now(), cause="operator", round_id=None)
        return to_public(fleet, s, task)


def cancel_task(fleet: Fleet, task_id: str, cause: str = "cancelled by operator") -> TaskPublic:
    """Cancel a task in any state before completion; its holder is told to drop it."""
    with fleet.writing() as s:
        task = _get(s, task_id)
        if task.status not in ALLOWED or CANCELLED not in ALLOWED[task.status]:
            raise Conflict(f"task {task_id} is {task.status}; it cannot be cancelled")
        now = fleet.now()
        holder = task.robot_id if task.status in HELD_STATES else None
        transition(s, task, CANCELLED, now, cause)
        task.ended_at = now
        if holder is not None:
            _end_assignment(s, task, now, CANCELLED)
            fleet.send(holder, protocol.Cancel(task=task.id, reason=cause))
        return to_public(fleet, s, task)


def requeue(fleet: Fleet, s: Session, task: Task, now: float, cause: str) -> None:
    """A held task that was not picked up goes back to the global queue, in its old place."""
    holder = task.robot_id
    transition(s, task, QUEUED, now, cause, holder)
    _end_assignment(s, task, now, "requeued")
    task.robot_id = None
    task.assign_at = None
    task.hold_order = None
    if holder is not None:
        fleet.send(holder, protocol.Cancel(task=task.id, reason=cause))


def fail(fleet: Fleet, s: Session, task: Task, now: float, cause: str) -> None:
    holder = task.robot_id
    transition(s, task, FAILED, now, cause, holder)
    _end_assignment(s, task, now, FAILED)
    task.ended_at = now
    if holder is not None:
        fleet.send(holder, protocol.Cancel(task=task.id, reason=cause))


def progress(fleet: Fleet, robot_id: str, task_id: str, event: str, reason: str = "") -> bool:
    """A robot reports ``picked_up``, ``completed`` or ``failed`` for a task it holds.

    Idempotent: a repeated report of a step already stored is accepted. ``False`` (and the
    robot is told to drop the task) when the robot does not hold it."""
    with fleet.writing() as s:
        task = s.scalar(select(Task).where(Task.id == task_id))
        if task is None or task.robot_id != robot_id:
            return False
        now = fleet.now()
        order = {ASSIGNED: 0, PICKED_UP: 1, COMPLETED: 2}
        if event == "failed":
            if task.status in HELD_STATES:
                fail(fleet, s, task, now, f"robot {robot_id} failed: {reason or 'no reason'}")
            return task.status == FAILED
        if task.status not in order:
            return False  # cancelled or failed meanwhile
        if order[task.status] >= order[event]:
            return True  # a repeated report
        if event == PICKED_UP:
            transition(s, task, PICKED_UP, now, f"robot {robot_id} picked up")
            task.pickup_at = now
        else:
            if task.status == ASSIGNED:  # pickup report lost: store both, pickup first
                transition(s, task, PICKED_UP, now, f"robot {robot_id} picked up (implied)")
                task.pickup_at = now
            transition(s, task, COMPLETED, now, f"robot {robot_id} completed")
            task.complete_at = now
            _end_assignment(s, task, now, COMPLETED)
            if task.basket_id is not None:
                basket = s.get(Basket, task.basket_id)
                if basket is not None:
                    basket.x, basket.y = task.end_x, task.end_y
        return True
