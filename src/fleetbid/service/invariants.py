"""The task invariants of SPEC §9, checked on the database itself (issue 8: faults, load).

:func:`check` reads the ``task``, ``assignment`` and ``event`` tables and returns every
violation it finds, one line each (empty: all hold):

- **one state**: every task is in one of the six states; a queued task has no holder, an
  assigned or picked-up one has one;
- **one holder**: a task has at most one open assignment, and while held, that assignment's
  robot is the task's holder; a task that is not held has no open assignment; the holdings of
  one task do not overlap in time;
- **no duplicate completion**: a task is completed at most once (one ``→ completed``
  transition, one assignment with outcome ``completed``), and a completed task has exactly one;
- **a consistent history**: the task's transitions, in the order stored, start with its
  creation (``→ queued``) and each starts where the previous one ended, the last ending in the
  task's state; every step is one the lifecycle allows;
- **nothing lost**: every id in ``acknowledged`` (tasks the API answered 201 for) exists.

The fault tests run it after every fault; ``fleetbid loadtest --db`` runs it after a load run.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from itertools import pairwise

from sqlalchemy import Engine, select

from fleetbid.service.db.models import (
    COMPLETED,
    HELD_STATES,
    QUEUED,
    TASK_STATES,
    Assignment,
    Event,
    Task,
)
from fleetbid.service.db.session import make_engine
from fleetbid.service.tasks import ALLOWED


def check(db: Engine | str, acknowledged: Iterable[str] = ()) -> list[str]:
    """Every violation of the task invariants in the database ``db`` (an engine or a URL)."""
    engine = make_engine(db) if isinstance(db, str) else db
    try:
        with engine.connect() as conn:
            tasks = conn.execute(select(Task.id, Task.status, Task.robot_id)).all()
            assignments = conn.execute(
                select(
                    Assignment.task_id,
                    Assignment.robot_id,
                    Assignment.at,
                    Assignment.ended_at,
                    Assignment.outcome,
                ).order_by(Assignment.id)
            ).all()
            events = conn.execute(
                select(Event.task_id, Event.from_status, Event.to_status)
                .where(Event.kind == "task", Event.to_status.is_not(None))  # not notes
                .order_by(Event.id)
            ).all()
    finally:
        if isinstance(db, str):
            engine.dispose()

    problems: list[str] = []
    by_task_a: dict[str, list[tuple[str, float, float | None, str | None]]] = defaultdict(list)
    for a in assignments:
        by_task_a[a.task_id].append((a.robot_id, a.at, a.ended_at, a.outcome))
    by_task_e: dict[str, list[tuple[str | None, str | None]]] = defaultdict(list)
    for e in events:
        if e.task_id is not None:
            by_task_e[e.task_id].append((e.from_status, e.to_status))

    known = set()
    for t in tasks:
        known.add(t.id)
        if t.status not in TASK_STATES:
            problems.append(f"task {t.id}: unknown state {t.status!r}")
            continue
        held = t.status in HELD_STATES
        if held and t.robot_id is None:
            problems.append(f"task {t.id}: {t.status} but held by no robot")
        if t.status == QUEUED and t.robot_id is not None:
            problems.append(f"task {t.id}: queued but held by {t.robot_id}")

        holdings = by_task_a.get(t.id, [])
        open_ = [h for h in holdings if h[2] is None]
        if len(open_) > 1:
            robots = ", ".join(h[0] for h in open_)
            problems.append(f"task {t.id}: held by {len(open_)} robots at once ({robots})")
        if held and open_ and open_[-1][0] != t.robot_id:
            problems.append(f"task {t.id}: holder {t.robot_id} but open assignment {open_[-1][0]}")
        if held and not open_:
            problems.append(f"task {t.id}: {t.status} without an open assignment")
        if not held and open_:
            problems.append(f"task {t.id}: {t.status} with an open assignment to {open_[0][0]}")
        for (_, _, end, _), (robot, start, _, _) in pairwise(holdings):
            if end is None or start < end:
                problems.append(f"task {t.id}: holding by {robot} overlaps the one before")

        history = by_task_e.get(t.id, [])
        completions = sum(to == COMPLETED for _, to in history)
        completed_a = sum(h[3] == COMPLETED for h in holdings)
        want = 1 if t.status == COMPLETED else 0
        if completions != want or completed_a != want:
            problems.append(
                f"task {t.id}: {t.status} with {completions} completion(s) and "
                f"{completed_a} completed assignment(s)"
            )
        if not history or history[0] != (None, QUEUED):
            problems.append(f"task {t.id}: history does not start with its creation")
            continue
        state = QUEUED
        for frm, to in history[1:]:
            if frm != state or to not in ALLOWED.get(state, ()):
                problems.append(f"task {t.id}: transition {frm} -> {to} after {state}")
                break
            state = str(to)
        else:
            if state != t.status:
                problems.append(f"task {t.id}: history ends in {state}, task is {t.status}")

    lost = sorted(set(acknowledged) - known)
    if lost:
        problems.append(f"{len(lost)} acknowledged task(s) lost: {', '.join(lost[:10])}")
    return problems
