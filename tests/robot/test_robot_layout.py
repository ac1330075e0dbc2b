"""The robot agent on a floor layout (SPEC §10, issue 6), without a server: the simulated
backend drives the floor's route node by node in the floor's edge steps, the Driver follows a
task's nodes, the Receiver bids on travel times, and the ZeroMQ protocol carries node ids in
fields that grid messages leave out."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fleetbid.contracts import protocol
from fleetbid.core.floor import Floor
from fleetbid.core.layout import Edge, Layout, Node, Station
from fleetbid.robot.backend import LayoutSimBackend
from fleetbid.robot.driver import Driver
from fleetbid.robot.receiver import Receiver


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def floor() -> Floor:
    """a(0,0) ⇄ b(4,0) ⇄ c(4,3), the lane b ⇄ c capped at 0.5 m/s; P at c, D at a."""
    nodes = [
        Node("a", 0, 0, Station("D", "drop")),
        Node("b", 4, 0),
        Node("c", 4, 3, Station("P", "pickup")),
    ]
    edges = [
        Edge("a", "b"),
        Edge("b", "a"),
        Edge("b", "c", max_speed=0.5),
        Edge("c", "b", max_speed=0.5),
    ]
    return Floor.from_layout(Layout("t", nodes, edges), speed=1.0)


def test_layout_backend__drives_the_route_in_the_floors_edge_steps() -> None:
    clock = Clock()
    f = floor()
    sim = LayoutSimBackend(f, "a", speed=1.0, clock=clock)
    sim.navigate("c")
    clock.t = 2.0
    assert sim.place() == ("a", "b", pytest.approx(0.5)) and sim.position() == (2.0, 0.0)
    clock.t = 4.0
    assert sim.place() == ("b", "c", 0.0)
    # b → c: 3 m at the lane's 0.5 m/s = 6 steps of 1 s (the floor's hop steps)
    assert int(f.hop_steps[f.node("b"), f.node("c")]) == 6
    clock.t = 7.0
    node, nxt, share = sim.place()
    assert (node, nxt) == ("b", "c") and share == pytest.approx(0.5)
    assert sim.position() == pytest.approx((4.0, 1.5))
    clock.t = 10.0
    assert sim.at("c") and sim.place() == ("c", None, None) and sim.metres == pytest.approx(7.0)
    sim.stop()
    clock.t = 20.0
    assert sim.at("c")


def test_layout_backend__on_the_fleets_clock_a_robot_drives_at_its_own_speed() -> None:
    """A robot of 2 m/s in a fleet whose clock is 1 m a step at 0.5 m/s (the ``registered``
    reply's ``step_speed``), one step 2 s: a → b, 4 m, is 1 step (2 s of driving at 2 m/s);
    b → c at the lane's 0.5 m/s, 3 m, is 3 steps (6 s). At the fleet's speed: 4 + 3 steps."""
    clock = Clock()
    fleet = Floor.from_layout(floor().layout, speed=0.5)
    f = fleet.with_speed(2.0)
    a, b, c = (f.node(n) for n in "abc")
    assert (int(f.hop_steps[a, c]), int(f.hop_steps[b, c]), int(f.travel[a, c])) == (1, 3, 4)
    assert int(fleet.travel[a, c]) == 7 and f.clock_speed == 0.5
    sim = LayoutSimBackend(f, "a", speed=2.0, clock=clock)
    assert sim.step_s == 2.0
    sim.navigate("c")
    clock.t = 1.0
    assert sim.place() == ("a", "b", pytest.approx(0.5))
    clock.t = 2.0
    assert sim.place() == ("b", "c", 0.0)
    clock.t = 5.0
    assert sim.place() == ("b", "c", pytest.approx(0.5))
    clock.t = 8.0
    assert sim.at("c") and sim.metres == pytest.approx(7.0)


def test_layout_backend__a_new_goal_takes_effect_at_the_end_of_the_edge() -> None:
    clock = Clock()
    sim = LayoutSimBackend(floor(), "a", speed=1.0, clock=clock)
    sim.navigate("c")
    clock.t = 1.0
    sim.navigate("a")  # it does not turn on the edge a → b
    clock.t = 4.0
    assert sim.place() == ("b", "a", 0.0)
    clock.t = 8.0
    assert sim.at("a") and sim.metres == pytest.approx(8.0)


def test_driver__follows_the_tasks_nodes_and_fails_a_task_off_its_layout() -> None:
    clock = Clock()
    driver = Driver(LayoutSimBackend(floor(), "b", speed=1.0, clock=clock))
    driver.assign(
        protocol.TaskInfo(
            id="t1", start=(4, 3), end=(0, 0), deadline=99, create=0, start_node="c", end_node="a"
        )
    )
    driver.assign(
        protocol.TaskInfo(
            id="t2", start=(0, 0), end=(4, 0), deadline=99, create=0, start_node="x", end_node="b"
        )
    )
    assert driver.effective_node() == 1  # the last task's end: b
    assert driver.step() == []
    clock.t = 6.0
    assert driver.step() == [("t1", "picked_up")]
    clock.t = 16.0
    assert driver.step() == [("t1", "completed"), ("t2", "failed")]
    assert driver.failed == [("t2", "its node is not on the robot's layout")]


def test_receiver__bids_on_travel_times_on_a_layout() -> None:
    from fleetbid.core.bidders import load_bidder

    f = floor()
    receiver = Receiver("r", 0, load_bidder("auction", None))
    tasks = [
        protocol.TaskInfo(
            id=f"t{i}", start=(0, 0), end=(0, 0), deadline=99, create=0, start_node=s, end_node=e
        )
        for i, (s, e) in enumerate((("c", "a"), ("b", "a"), ("q", "a")))
    ]
    msg = protocol.Announce(
        round=1, t=0, lookahead=3, queue=0, grid=(5, 4), horizon=100, tasks=tasks, map_id="t"
    )
    bid = receiver.on_announce_layout(msg, f, f.node("a"), 0)
    assert bid is not None and [b.task for b in bid.bids] == ["t1"]  # b (4 steps) before c (10)


def test_protocol__layout_fields_round_trip_and_grid_messages_are_unchanged() -> None:
    grid = protocol.TaskInfo(id="a", start=(0, 1), end=(2, 3), deadline=5, create=1)
    assert json.loads(protocol.encode(protocol.Assign(task=grid)))["task"] == {
        "id": "a",
        "start": [0, 1],
        "end": [2, 3],
        "ability": 0,
        "deadline": 5,
        "create": 1,
        "status": "queued",
    }
    beat = protocol.Heartbeat(robot="r", position=(1.0, 2.0), battery=1.0, distance=0.0)
    assert set(json.loads(protocol.encode(beat))) == {
        "v", "token", "type", "robot", "position", "battery", "status", "distance", "tasks",
    }  # fmt: skip
    on_layout = protocol.Heartbeat(
        robot="r",
        position=(1.0, 2.0),
        battery=1.0,
        distance=0.0,
        node="b",
        next_node="c",
        progress=0.25,
    )
    back = protocol.parse_robot_message(protocol.encode(on_layout))
    assert isinstance(back, protocol.Heartbeat)
    assert (back.node, back.next_node, back.progress) == ("b", "c", 0.25)
    info = protocol.TaskInfo(
        id="a", start=(0, 1), end=(2, 3), deadline=5, create=1, start_node="c", end_node="a"
    )
    msg = protocol.parse_server_message(protocol.encode(protocol.Assign(task=info)))
    assert (msg.task.start_node, msg.task.end_node) == ("c", "a")
    assert np.isfinite(back.position[0])


def test_protocol__a_robots_speed_and_the_clocks_step_speed_are_optional_fields() -> None:
    plain = protocol.Register(robot="r", position=(0.0, 0.0))
    assert "speed" not in json.loads(protocol.encode(plain))  # left out when not given
    fast = protocol.parse_robot_message(
        protocol.encode(protocol.Register(robot="r", position=(0.0, 0.0), speed=250.0))
    )
    assert isinstance(fast, protocol.Register) and fast.speed == 250.0
    for bad in (0, -1, "inf", "nan"):
        raw = json.loads(protocol.encode(plain)) | {"speed": bad}
        with pytest.raises(ValueError, match="speed"):
            protocol.Register.model_validate_json(json.dumps(raw))
    reply = protocol.Registered(
        robot="r", task_endpoint="a", bidding_endpoint="b", heartbeat_s=1.0, step_speed=0.26
    )
    back = protocol.parse_server_message(protocol.encode(reply))
    assert isinstance(back, protocol.Registered) and back.step_speed == 0.26
