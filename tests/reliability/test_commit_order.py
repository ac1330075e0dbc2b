"""Commands reach robots only after the database has committed what they announce.

The handlers used to put ``assign`` and ``cancel`` on the command port inside the open
transaction, and the brokers' thread sent them at once: with a slow commit and a SIGKILL, a
robot completed a task the database still had ``queued``. Now :meth:`Fleet.writing` keeps the
transaction's commands in an outbox, sends them after a successful commit and drops them on a
rollback. Here a command port records, for every command, what a second connection to the
database sees at the moment it is sent (only committed data), on SQLite, MariaDB and PostgreSQL.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from pydantic import BaseModel
from sqlalchemy import Engine, event, select

from fleetbid.contracts import protocol
from fleetbid.service import robots, tasks
from fleetbid.service.auctioneer import Auctioneer
from fleetbid.service.db.models import AuctionRound, Task
from fleetbid.service.db.session import make_engine
from fleetbid.service.fleet import Fleet
from fleetbid.service.schemas import TaskCreate
from fleetbid.service.settings import Settings
from support.databases import db_url

__all__ = ["db_url"]  # the fixture: SQLite, MariaDB and PostgreSQL


class Recorder:
    """A command port that notes each command with the task's state as committed then."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.sent: list[tuple[str, str, str | None, str | None]] = []

    def send(self, robot_id: str, msg: BaseModel) -> None:
        task = getattr(msg, "task", None)
        task_id = task.id if isinstance(task, protocol.TaskInfo) else task
        seen = holder = None
        if isinstance(task_id, str):
            with self.engine.connect() as conn:
                row = conn.execute(
                    select(Task.status, Task.robot_id).where(Task.id == task_id)
                ).first()
            if row is not None:
                seen, holder = row.status, row.robot_id
        self.sent.append((robot_id, type(msg).__name__, seen, holder))


@pytest.fixture
def fleet(db_url: str) -> Iterator[tuple[Fleet, Recorder]]:
    ctx = Fleet(Settings(db=db_url, heartbeat_timeout_s=1.0))
    ctx.open()
    other = make_engine(db_url)  # a second connection pool: it sees only committed rows
    port = Recorder(other)
    ctx.commands = port
    try:
        yield ctx, port
    finally:
        other.dispose()
        ctx.engine.dispose()


def _robot(fleet: Fleet, rid: str, ability: int = 0) -> None:
    robots.register(fleet, rid, rid, ability, (0.0, 0.0), 1.0, bidder="server")


def _task(fleet: Fleet, tid: str, **fields: Any) -> None:
    tasks.create_task(fleet, TaskCreate(id=tid, start=[1, 1], end=[3, 3], **fields))


def test_commit_order__commands_are_sent_after_the_commit(fleet: tuple[Fleet, Recorder]) -> None:
    ctx, port = fleet
    _robot(ctx, "r1")
    _robot(ctx, "r2")

    _task(ctx, "op")  # an operator's assignment (tasks.award)
    tasks.assign_task(ctx, "op", "r1")
    assert port.sent == [("r1", "Assign", "assigned", "r1")]

    _task(ctx, "born-assigned", robot="r2")  # created and awarded in one transaction
    assert port.sent[-1] == ("r2", "Assign", "assigned", "r2")

    port.sent.clear()  # an auction round (tasks.award_many)
    for i in range(2):
        _task(ctx, f"a{i}")
    ctx.run.queue = 3
    rnd = Auctioneer(ctx, publish=lambda _msg: None).run_round(wait=False)
    assert rnd is not None and len(rnd.awards) == 2
    assert sorted(port.sent) == sorted((a.robot, "Assign", "assigned", a.robot) for a in rnd.awards)

    port.sent.clear()  # cancel
    tasks.cancel_task(ctx, "op")
    assert port.sent == [("r1", "Cancel", "cancelled", "r1")]  # the holder stays on record

    port.sent.clear()  # a removed robot: its tasks re-queued (tasks.requeue), then it is told
    with ctx.session() as s:
        held = [t.id for t in tasks.held_tasks(s, "r2")]
    assert held
    robots.remove(ctx, "r2")
    cancels = [x for x in port.sent if x[1] == "Cancel"]
    assert sorted(cancels) == sorted(("r2", "Cancel", "queued", None) for _ in held)
    assert port.sent[-1][:2] == ("r2", "Error")


def test_commit_order__a_rollback_sends_nothing(fleet: tuple[Fleet, Recorder]) -> None:
    ctx, port = fleet
    _robot(ctx, "r1")
    _task(ctx, "t1")
    _task(ctx, "t2")

    # An award in a transaction that fails afterwards: nothing is sent, nothing stored.
    with pytest.raises(RuntimeError, match="after the award"), ctx.writing() as s:
        task = s.scalar(select(Task).where(Task.id == "t1"))
        robot = s.scalar(select(robots.AMR).where(robots.AMR.id == "r1"))
        assert task is not None and robot is not None
        tasks.award(ctx, s, task, robot, ctx.now(), cause="operator", round_id=None)
        raise RuntimeError("after the award")
    assert port.sent == []
    assert tasks.get_task(ctx, "t1").status == "queued"

    # A round whose commit fails (the database refuses it): no robot hears of its awards.
    def refuse(_session: Any) -> None:
        raise RuntimeError("commit refused")

    event.listen(ctx.sessions, "before_commit", refuse)
    try:
        with pytest.raises(RuntimeError, match="commit refused"):
            Auctioneer(ctx, publish=lambda _msg: None).run_round(wait=False)
    finally:
        event.remove(ctx.sessions, "before_commit", refuse)
    assert port.sent == []
    with ctx.session() as s:
        assert s.scalar(select(AuctionRound.id)) is None
    assert {tasks.get_task(ctx, t).status for t in ("t1", "t2")} == {"queued"}

    # Nested transactions keep their own outboxes: the inner one's command goes at its commit,
    # the outer one's, rolled back, never.
    with pytest.raises(RuntimeError, match="outer"), ctx.writing():
        ctx.send("r1", protocol.Pause())
        with ctx.writing():
            ctx.send("r1", protocol.Resume())
        assert [x[1] for x in port.sent] == ["Resume"]
        raise RuntimeError("outer")
    assert [x[1] for x in port.sent] == ["Resume"]

    # Outside a transaction a command goes at once; after a failed one, the next works.
    ctx.send("r1", protocol.Pause())
    tasks.assign_task(ctx, "t1", "r1")
    assert [x[1:3] for x in port.sent] == [
        ("Resume", None),
        ("Pause", None),
        ("Assign", "assigned"),
    ]
