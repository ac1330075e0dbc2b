"""A fleet of mixed speeds on one clock (SPEC §10 time, issue 20: the factsheet's speedMax):
``Floor.with_speed`` and ``AuctionView(agent_floors=…)``, what the dispatchers see."""

from __future__ import annotations

import numpy as np
import pytest

from fleetbid.core.dispatchers import dispatch_round, get_dispatcher
from fleetbid.core.floor import Floor
from fleetbid.core.layout import Layout, read_json
from fleetbid.core.types import AuctionView


def corridor() -> Layout:
    """a ── 4 m ── b ── 4 m ── c ── 2 m (max 0.5 m/s) ── d, all two-way."""
    return read_json(
        {
            "format": "fleetbid-layout",
            "map_id": "corridor",
            "nodes": [
                {"id": "a", "x": 0, "y": 0},
                {"id": "b", "x": 4, "y": 0},
                {"id": "c", "x": 8, "y": 0},
                {"id": "d", "x": 10, "y": 0},
            ],
            "edges": [
                {"from": "a", "to": "b", "two_way": True},
                {"from": "b", "to": "c", "two_way": True},
                {"from": "c", "to": "d", "two_way": True, "max_speed": 0.5},
            ],
        }
    )


def test_with_speed__the_same_clock_other_travel_times():
    fleet = Floor.from_layout(corridor(), 1.0)
    fast, slow = fleet.with_speed(2.0), fleet.with_speed(0.5)
    assert fleet.with_speed(1.0) is fleet
    assert fleet.clock_speed == fast.clock_speed == slow.clock_speed == 1.0
    a, c, d = (fleet.node(n) for n in "acd")
    assert int(fleet.travel[a, c]) == 8  # 1 m a step at the fleet's speed
    assert int(fast.travel[a, c]) == 4 and int(slow.travel[a, c]) == 16
    # the 0.5 m/s edge: 4 steps for everyone at or above 0.5 m/s
    assert int(fleet.travel[c, d]) == int(fast.travel[c, d]) == int(slow.travel[c, d]) == 4
    assert fast.with_speed(0.5).travel.tolist() == slow.travel.tolist()  # the clock stays
    assert fast.route(a, d) == fleet.route(a, d)


def view(floor: Floor, nodes: list[str], floors: tuple[Floor, ...] | None) -> AuctionView:
    a = len(nodes)
    return AuctionView(
        grid=(11, 1),
        t=0,
        queue_capacity=0,
        agent_pos=np.array([[floor.node(n)] for n in nodes], dtype=np.int64),
        agent_ability=np.zeros(a, dtype=np.int64),
        agent_held=np.zeros(a, dtype=np.int64),
        agent_eligible=np.ones(a, dtype=bool),
        slot_valid=np.ones(1, dtype=bool),
        task_start=np.array([[floor.node("c")]], dtype=np.int64),
        task_end=np.array([[floor.node("d")]], dtype=np.int64),
        task_ability=np.zeros(1, dtype=np.int64),
        task_deadline=np.array([100], dtype=np.int64),
        task_create=np.zeros(1, dtype=np.int64),
        max_steps=200,
        floor=floor,
        agent_floors=floors,
    )


@pytest.mark.parametrize("dispatcher", ["greedy", "hungarian", "auction"])
def test_dispatchers__a_robot_four_times_as_fast_and_twice_as_far_wins(dispatcher: str):
    fleet = Floor.from_layout(corridor(), 1.0)
    same = view(fleet, ["b", "a"], None)  # b is 4 steps from c, a is 8
    assert same.distance_to_start().tolist() == [[4], [8]]
    mixed = view(fleet, ["b", "a"], (fleet, fleet.with_speed(4.0)))  # a: 2 edges of 1 step
    assert mixed.distance_to_start().tolist() == [[4], [2]]
    # steps are rounded per edge (SPEC §10): at 2.5 m/s each 4 m edge takes 2 steps, a tie
    assert view(fleet, ["b", "a"], (fleet, fleet.with_speed(2.5))).distance_to_start()[1, 0] == 4
    rule = get_dispatcher(dispatcher)
    for v, winner in ((same, 0), (mixed, 1)):
        bids = rule(v, np.random.default_rng(0))
        assert dispatch_round(v, bids).tolist() == [winner], bids


def test_agent_floors__rows_grouped_by_class_keep_their_order():
    fleet = Floor.from_layout(corridor(), 1.0)
    half = fleet.with_speed(0.5)
    v = view(fleet, ["a", "b", "d", "a"], (half, fleet, half, fleet))
    assert v.distance_to_start()[:, 0].tolist() == [16, 4, 4, 8]
