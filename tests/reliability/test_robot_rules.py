"""The registry's rules for what robots say about themselves (``service/robots.py``).

- a robot id belongs to one transport: a ZeroMQ or REST robot cannot register under the id of a
  VDA 5050 vehicle (``claim_robot_id``), new robots are stored ``zmq``, and commands go by the
  transport stored on the robot (``assembly.CommandRouter``);
- a robot that registers again with a lower ability gives back the tasks it can no longer do
  (re-queued; a load it already carries stays with it, with an operator alert);
- the odometer never runs backwards (a smaller report keeps the stored value, one warning);
- a robot lost while carrying a load raises an operator alert after ``load_loss_timeout_s``
  (once), the same function as the VDA 5050 master's vehicles that go away.
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel
from sqlalchemy import select

from fleetbid.contracts import protocol
from fleetbid.service import robots, tasks
from fleetbid.service.assembly import CommandRouter
from fleetbid.service.db.models import AMR, VDA5050, ZMQ
from fleetbid.service.fleet import Fleet
from fleetbid.service.robots import RobotIdTaken, claim_robot_id
from fleetbid.service.schemas import TaskCreate
from fleetbid.service.settings import Settings
from support.common import wait_until
from support.databases import db_url
from support.reliability import Live
from support.robots import RobotProcs

__all__ = ["db_url"]  # the fixture: SQLite, MariaDB and PostgreSQL


class Port:
    def __init__(self) -> None:
        self.sent: list[tuple[str, BaseModel]] = []

    def send(self, robot_id: str, msg: BaseModel) -> None:
        self.sent.append((robot_id, msg))


class FakeMaster(Port):
    def __init__(self, owned: set[str]) -> None:
        super().__init__()
        self.owned = owned

    def owns(self, robot_id: str) -> bool:
        return robot_id in self.owned

    def command(self, robot_id: str, msg: BaseModel) -> None:
        self.send(robot_id, msg)


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[tuple[Fleet, Port]]:
    ctx = Fleet(Settings(db=f"sqlite:///{tmp_path / 'fleet.db'}"))
    ctx.open()
    port = Port()
    ctx.commands = port
    yield ctx, port
    ctx.engine.dispose()


def _register(ctx: Fleet, rid: str, ability: int = 0, transport: str = ZMQ) -> Any:
    return robots.register(ctx, rid, rid, ability, (0.0, 0.0), 1.0, "server", transport=transport)


# ----------------------------------------------------------------------------- transports


def test_rules__an_id_belongs_to_one_transport(fleet: tuple[Fleet, Port]) -> None:
    ctx, _ = fleet
    _register(ctx, "agv-1", transport=VDA5050)
    _register(ctx, "amr-1")
    with pytest.raises(RobotIdTaken, match="belongs to a VDA 5050 vehicle"):
        _register(ctx, "agv-1")  # ZeroMQ or REST under a vehicle's id
    with pytest.raises(RobotIdTaken, match="belongs to a ZeroMQ or REST robot"):
        _register(ctx, "amr-1", transport=VDA5050)
    _register(ctx, "agv-1", ability=1, transport=VDA5050)  # its own transport: fine
    with ctx.session() as s:
        stored = {r.id: (r.transport, r.name) for r in s.scalars(select(AMR))}
        assert stored == {"agv-1": (VDA5050, "agv-1"), "amr-1": (ZMQ, "amr-1")}
        with pytest.raises(RobotIdTaken) as err:
            claim_robot_id(s, "agv-1", ZMQ)
        assert err.value.status_code == 409 and err.value.owner == VDA5050
        assert claim_robot_id(s, "new-1", ZMQ) is None
        with pytest.raises(ValueError, match="unknown transport"):
            claim_robot_id(s, "new-1", "carrier-pigeon")
    robots.remove(ctx, "agv-1")  # a removed robot's id may be taken by the other transport
    _register(ctx, "agv-1")
    with ctx.session() as s:
        assert s.scalar(select(AMR.transport).where(AMR.id == "agv-1")) == ZMQ


def test_rules__commands_are_routed_by_the_stored_transport(fleet: tuple[Fleet, Port]) -> None:
    ctx, _ = fleet
    _register(ctx, "agv-1", transport=VDA5050)
    _register(ctx, "amr-1")
    brokers = Port()
    master = FakeMaster(owned={"amr-1"})  # even were the master to claim it: it is a zmq id
    router = CommandRouter(ctx, brokers, master)  # type: ignore[arg-type]
    router.send("agv-1", protocol.Pause())
    router.send("amr-1", protocol.Resume())
    router.send("stranger", protocol.Pause())  # not in the database: the brokers
    assert [r for r, _ in master.sent] == ["agv-1"]
    assert [r for r, _ in brokers.sent] == ["amr-1", "stranger"]


def test_rules__zmq_and_rest_registration_refuse_a_vehicles_id(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, "fleetbid.service.brokers")
    live = Live(f"sqlite:///{tmp_path / 'fleet.db'}")
    procs = RobotProcs(tmp_path)
    try:
        robots.register(live.fleet, "agv-1", "AGV", 0, (0.0, 0.0), 1.0, "server", VDA5050)
        r = live.client.post("/api/robots", json={"id": "agv-1", "ability": 2})
        assert r.status_code == 409 and "VDA 5050 vehicle" in r.text, r.text
        r = live.client.post("/api/robots", json={"id": "rest-1"})
        assert r.status_code == 201, r.text
        agent = procs.spawn(live.command, "agv-1", (3, 3), ability=2)  # an agent under its id
        procs.spawn(live.command, "amr-1", (1, 1))
        live.wait_online("amr-1")
        wait_until(
            lambda: live.fleet.brokers.rejected_by_reason.get("invalid", 0) >= 1,
            10,
            "the agent's registration refused",
        )
        with live.fleet.session() as s:
            rows = {r.id: r for r in s.scalars(select(AMR))}
        refused = [r.getMessage() for r in caplog.records]  # the brokers' sampled log lines
        assert {k: v.transport for k, v in rows.items()} == {
            "agv-1": VDA5050, "rest-1": ZMQ, "amr-1": ZMQ
        }  # fmt: skip
        assert rows["agv-1"].name == "AGV" and rows["agv-1"].ability == 0  # untouched
        assert any("belongs to a VDA 5050 vehicle" in c for c in refused), refused
        # the agent is told why and stops, rather than registering again for ever
        assert agent.wait(20) is not None
        assert "belongs to a VDA 5050 vehicle" in (tmp_path / "agv-1.log").read_text()
    finally:
        procs.close()
        live.stop()


# ----------------------------------------------------------------------------- ability


def test_rules__a_lower_ability_gives_back_what_the_robot_cannot_do(
    fleet: tuple[Fleet, Port],
) -> None:
    ctx, port = fleet
    _register(ctx, "r1", ability=2)
    for tid, ability in (("carried", 2), ("heavy", 2), ("light", 0)):
        tasks.create_task(ctx, TaskCreate(id=tid, start=[1, 1], end=[3, 3], ability=ability))
        tasks.assign_task(ctx, tid, "r1")
    assert tasks.progress(ctx, "r1", "carried", "picked_up")
    port.sent.clear()

    _, held, _ = _register(ctx, "r1", ability=1)
    assert [t.id for t in held] == ["carried", "light"]  # what the reply tells the robot
    heavy = tasks.get_task(ctx, "heavy")
    assert heavy.status == "queued" and heavy.robot is None
    assert "ability 1 < 2" in heavy.events[-1].cause
    assert [(r, type(m).__name__, getattr(m, "task", None)) for r, m in port.sent] == [
        ("r1", "Cancel", "heavy")
    ]
    carried = tasks.get_task(ctx, "carried")
    assert carried.status == "picked_up" and carried.robot == "r1"
    alerts = [e for e in carried.events if e.kind == robots.ALERT]
    assert len(alerts) == 1 and "while carrying the load" in alerts[0].cause
    assert robots.get_robot(ctx, "r1").ability == 1
    port.sent.clear()
    _register(ctx, "r1", ability=1)  # the same ability again: nothing changes
    assert port.sent == [] and tasks.get_task(ctx, "light").robot == "r1"


# ----------------------------------------------------------------------------- odometer


def test_rules__the_odometer_never_runs_backwards(
    fleet: tuple[Fleet, Port], caplog: pytest.LogCaptureFixture
) -> None:
    ctx, _ = fleet
    _register(ctx, "r1")

    def report(distance: float) -> float:
        rep = robots.Report((1.0, 1.0), 0.9, "idle", distance, ctx.now())
        robots.apply_reports(ctx, {"r1": rep})
        return robots.get_robot(ctx, "r1").distance

    caplog.set_level(logging.WARNING, "fleetbid.service.robots")
    assert report(10.0) == 10.0
    assert report(4.0) == 10.0  # backwards: kept
    assert report(0.0) == 10.0
    assert report(12.5) == 12.5  # forwards again
    assert report(float("nan")) == 12.5
    warnings = [r for r in caplog.records if "odometer" in r.getMessage()]
    assert len(warnings) == 1 and "r1" in warnings[0].getMessage()


# ----------------------------------------------------------------------------- lost loads


def test_rules__a_robot_killed_carrying_a_load_raises_one_operator_alert(tmp_path: Path) -> None:
    # the loss timeout well beyond the heartbeat's, so that the test sees the robot offline
    # before the alert is due even when a loaded machine polls late
    live = Live(
        f"sqlite:///{tmp_path / 'fleet.db'}", heartbeat_timeout_s=1.0, load_loss_timeout_s=4.0
    )
    procs = RobotProcs(tmp_path, cell_s=0.4)
    try:
        proc = procs.spawn(live.command, "amr-1", (0, 0))
        live.wait_online("amr-1")
        task = live.post_task([1, 0], [9, 9])["id"]  # ~17 cells after pickup: 7 s
        live.wait_status(task, "picked_up", 15)
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        wait_until(lambda: live.robot("amr-1")["status"] == "offline", 10, "offline")  # type: ignore[index]

        def alerts() -> list[dict[str, Any]]:
            return [e for e in live.task(task)["events"] if e["kind"] == robots.ALERT]

        assert not alerts()  # not before the loss timeout
        found = wait_until(alerts, 10, "the operator alert")
        assert "lost while carrying the load" in found[0]["cause"] and found[0]["robot"] == "amr-1"
        time.sleep(1.0)  # still one
        assert len(alerts()) == 1
        detail = live.task(task)
        assert detail["status"] == "picked_up" and detail["robot"] == "amr-1"
        # it comes back and delivers; a later loss would raise a new alert
        x, y = live.robot("amr-1")["cell"]  # type: ignore[index]
        procs.cell_s = 0.05
        procs.spawn(live.command, "amr-1", (x, y))
        live.wait_status(task, "completed", 30)
        assert len(alerts()) == 1
    finally:
        procs.close()
        live.stop()


def test_rules__lost_load_alerts_on_every_database(db_url: str) -> None:
    ctx = Fleet(Settings(db=db_url, load_loss_timeout_s=5.0))
    ctx.open()
    ctx.commands = Port()
    try:
        _register(ctx, "r1")
        _register(ctx, "r2")
        for tid, rid in (("t1", "r1"), ("t2", "r2")):
            tasks.create_task(ctx, TaskCreate(id=tid, start=[1, 1], end=[3, 3]))
            tasks.assign_task(ctx, tid, rid)
            assert tasks.progress(ctx, rid, tid, "picked_up")
        assert robots.alert_lost_loads(ctx) == []  # both online
        with ctx.writing() as s:
            for robot in s.scalars(select(AMR)):
                carried = robots.take_offline(
                    ctx, s, robot, ctx.now(), event="test", requeue_cause="test"
                )
                assert len(carried) == 1
                robot.last_seen = ctx.now() - (10.0 if robot.id == "r1" else 1.0)
        assert robots.alert_lost_loads(ctx) == ["t1"]  # r2 silent only 1 s
        assert robots.alert_lost_loads(ctx) == []  # once
        with ctx.writing() as s:
            r2 = s.scalar(select(AMR).where(AMR.id == "r2"))
            assert r2 is not None
            r2.last_seen = ctx.now() - 10.0
        assert robots.alert_lost_loads(ctx) == ["t2"]
        assert tasks.get_task(ctx, "t1").status == "picked_up"
    finally:
        ctx.engine.dispose()


def test_rules__an_agent_back_with_a_lower_ability_keeps_only_what_it_can_do(
    tmp_path: Path,
) -> None:
    live = Live(f"sqlite:///{tmp_path / 'fleet.db'}", queue=1, lookahead=2)
    procs = RobotProcs(tmp_path, cell_s=0.3)
    try:
        proc = procs.spawn(live.command, "amr-1", (0, 0), ability=2)
        live.wait_online("amr-1", 40)
        carried = live.post_task([1, 0], [9, 9], ability=2)["id"]
        live.wait_status(carried, "picked_up", 15)
        heavy = live.post_task([2, 2], [2, 8], ability=2)["id"]
        wait_until(lambda: live.task(heavy)["robot"] == "amr-1", 10, "the second task held")
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        x, y = live.robot("amr-1")["cell"]  # type: ignore[index]
        procs.cell_s = 0.05
        procs.spawn(live.command, "amr-1", (x, y), ability=1)  # back, with less ability
        wait_until(lambda: live.task(heavy)["status"] == "queued", 20, "the heavy task back")
        detail = live.task(heavy)
        assert detail["robot"] is None and "ability 1 < 2" in detail["events"][-1]["cause"]
        assert live.wait_status(carried, "completed", 30)["robot"] == "amr-1"  # delivered
        ops = [e for e in live.task(carried)["events"] if e["kind"] == robots.ALERT]
        assert len(ops) == 1 and "while carrying the load" in ops[0]["cause"]
        assert live.robot("amr-1")["ability"] == 1  # type: ignore[index]
        time.sleep(1.0)
        assert live.task(heavy)["status"] == "queued"  # nobody can take it now
    finally:
        procs.close()
        live.stop()
