"""The traffic planner of SPEC §10 (``fleetbid.core.traffic``): PIBT moves with no two robots on
one node or edge, no swaps, edges of several steps, the dead-end spur lock, goals no route
reaches, bad input, determinism, and the replay checker :func:`count_conflicts` itself.

Every run here logs :meth:`Traffic.position` after each step and replays the log with
:func:`count_conflicts`, which checks the moves independently of the planner.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.floor import Floor, floor_of
from fleetbid.core.layout import Edge, Layout, Node, Station
from fleetbid.core.layout.movingai import build_layout
from fleetbid.core.traffic import (
    Traffic,
    TrafficError,
    count_conflicts,
    roads_of,
    traffic_summary,
)

# ----------------------------------------------------------------------------- helpers


def two_way(a: str, b: str, length: float | None = 1.0) -> list[Edge]:
    return [Edge(a, b, length), Edge(b, a, length)]


def ring_layout(
    n: int,
    *,
    long: dict[int, float] | None = None,
    extra_nodes: Sequence[Node] = (),
    extra_edges: Sequence[Edge] = (),
    map_id: str = "ring",
) -> Layout:
    """A two-way ring ``r0 … r{n-1}``; ``long[i]`` is the length of edge ``r{i}``–``r{i+1}``."""
    long = long or {}
    nodes = [Node(f"r{i}", float(i), 0.0) for i in range(n)]
    edges: list[Edge] = []
    for i in range(n):
        edges += two_way(f"r{i}", f"r{(i + 1) % n}", long.get(i, 1.0))
    return Layout(map_id, [*nodes, *extra_nodes], [*edges, *extra_edges])


def drive(
    floor: Floor,
    starts: Sequence[int],
    goals: Sequence[int],
    steps: int,
    *,
    seed: int = 0,
    then_idle: bool = False,
) -> tuple[Traffic, np.ndarray, np.ndarray, list]:
    """Run ``steps`` steps toward fixed ``goals``; ``then_idle``: a robot that reaches its goal
    becomes idle (goal -1). Returns the planner, the ``(steps+1, A, 3)`` log, whether each robot
    reached its goal at some step, and every step's :class:`StepMoves`."""
    traffic = Traffic(floor, starts, seed=seed)
    goal = np.asarray(goals, dtype=np.int64).copy()
    target = goal.copy()
    log = [traffic.position()]
    reached = np.zeros(len(starts), dtype=bool)
    moves = []
    for _ in range(steps):
        m = traffic.step(goal)
        moves.append(m)
        log.append(traffic.position())
        here = (traffic.next < 0) & (traffic.node == target)
        reached |= here
        if then_idle:
            goal[here] = -1
    return traffic, np.asarray(log), reached, moves


def on_edge(row: np.ndarray, a: int, b: int) -> int:
    """How many robots of a log row are on edge ``a → b`` or ``b → a``."""
    nxt = row[:, 1] >= 0
    ends = {a, b}
    return int(sum(nxt[j] and {int(row[j, 0]), int(row[j, 1])} == ends for j in range(len(row))))


def has_articulation_point(n: int, adj: Sequence[set[int]]) -> bool:
    """Whether removing one node disconnects the (connected) undirected graph."""

    def connected_without(cut: int) -> bool:
        rest = [u for u in range(n) if u != cut]
        if not rest:
            return True
        seen = {rest[0]}
        todo = [rest[0]]
        while todo:
            u = todo.pop()
            for v in adj[u]:
                if v != cut and v not in seen:
                    seen.add(v)
                    todo.append(v)
        return len(seen) == len(rest)

    return any(not connected_without(u) for u in range(n))


def undirected(floor: Floor) -> list[set[int]]:
    roads = roads_of(floor)
    adj: list[set[int]] = [set() for _ in range(floor.num_nodes)]
    for u in range(floor.num_nodes):
        for v, _ in roads.neighbours(u):
            adj[u].add(v)
            adj[v].add(u)
    return adj


# ----------------------------------------------------------------------------- 1. head-on


def test_head_on__both_reach_goals_on_a_ladder():
    floor = floor_of("grid:5x2")  # a corridor of 5 with a parallel lane: every edge on a cycle
    for seed in range(4):
        traffic, log, reached, _ = drive(floor, [0, 4], [4, 0], 40, seed=seed)
        assert reached.all(), seed
        assert traffic.node.tolist() == [4, 0]
        assert (traffic.next == -1).all()
        assert count_conflicts(floor, log).total == 0


def corridor_with_pocket() -> Floor:
    ids = [f"c{i}" for i in range(5)]
    nodes = [Node(i, float(k), 0.0) for k, i in enumerate(ids)] + [Node("p", 2.0, 1.0)]
    edges = [e for a, b in itertools.pairwise(ids) for e in two_way(a, b)]
    return floor_of(Layout("pocket", nodes, [*edges, *two_way("c2", "p")]))


def test_summary__what_layout_check_reports_for_traffic():
    # a tree: no loop, so no core and no spur, all of it without PIBT's guarantee
    assert traffic_summary(corridor_with_pocket()) == {
        "core_nodes": 0, "spurs": 0, "spur_nodes": 0, "tree_nodes": 6, "core_bridges": 0,
    }  # fmt: skip
    # two rings of 4 joined by a corridor of two lanes, and a dead end of 2 nodes off one ring
    a = ring_layout(4, map_id="two-rings")
    b_nodes = [Node(f"s{i}", 10.0 + i, 0.0) for i in range(4)]
    b_edges = [e for i in range(4) for e in two_way(f"s{i}", f"s{(i + 1) % 4}")]
    links = [Node("m", 6.0, 0.0), Node("x", 0.0, 5.0), Node("y", 0.0, 6.0)]
    lanes = [*two_way("r2", "m"), *two_way("m", "s0"), *two_way("r0", "x"), *two_way("x", "y")]
    floor = floor_of(
        Layout("two-rings", [*a.nodes, *b_nodes, *links], [*a.edges, *b_edges, *lanes])
    )
    assert traffic_summary(floor) == {
        "core_nodes": 9, "spurs": 1, "spur_nodes": 2, "tree_nodes": 0, "core_bridges": 2,
    }  # fmt: skip
    shipped = traffic_summary(floor_of("fleetbid-warehouse"))
    assert shipped["core_nodes"] + shipped["spur_nodes"] == 259
    assert shipped["spurs"] == len(roads_of(floor_of("fleetbid-warehouse")).spur_exit) > 0
    assert shipped["tree_nodes"] == shipped["core_bridges"] == 0


def test_head_on__corridor_with_pocket_never_conflicts():
    floor = corridor_with_pocket()
    assert (roads_of(floor).spur == -1).all()  # a tree: no core, so no spurs either
    for seed in range(4):
        _, log, _, _ = drive(floor, [0, 4], [4, 0], 40, seed=seed)
        assert count_conflicts(floor, log).total == 0


@pytest.mark.xfail(
    strict=True,
    reason="known limitation: a floor with no cycle has no core; PIBT does not use the side "
    "pocket and the two robots block each other for ever (module docstring: no guarantee)",
)
def test_head_on__corridor_with_pocket_reaches_goals():
    floor = corridor_with_pocket()
    _, _, reached, _ = drive(floor, [0, 4], [4, 0], 60, seed=0)
    assert reached.all()


# ----------------------------------------------------------------------------- 2. no swaps


def test_no_swap__two_cells():
    floor = floor_of("grid:2x1")
    _, log, reached, moves = drive(floor, [0, 1], [1, 0], 10)
    assert not reached.any()
    assert (log[:, :, 0] == [0, 1]).all() and (log[:, :, 1] == -1).all()  # both stay, always
    assert all(m.waited.all() and not m.moved.any() for m in moves)
    assert count_conflicts(floor, log).total == 0
    swap = np.array([[[0, -1, 0], [1, -1, 0]], [[1, -1, 0], [0, -1, 0]]])
    c = count_conflicts(floor, swap)
    assert (c.vertex, c.edge, c.invalid) == (0, 1, 0)
    assert "robots 0 and 1 on edge" in c.first[0]


# ----------------------------------------------------------------------------- 3. the checker


def long_edge_floor() -> Floor:
    """A 4-node two-way ring whose edges a–b and c–d take 3 steps (b–c and d–a one)."""
    nodes = [Node("a", 0, 0), Node("b", 3, 0), Node("c", 3, 1), Node("d", 0, 1)]
    edges = [
        *two_way("a", "b", 3.0),
        *two_way("b", "c", 1.0),
        *two_way("c", "d", 3.0),
        *two_way("d", "a", 1.0),
    ]
    return floor_of(Layout("long", nodes, edges))


def test_count_conflicts__vertex_teleport_and_bad_edge_steps():
    corridor = floor_of("grid:3x1")
    valid = [
        [[0, -1, 0], [2, -1, 0]],
        [[1, -1, 0], [2, -1, 0]],
        [[1, -1, 0], [2, -1, 0]],
        [[0, -1, 0], [1, -1, 0]],
    ]
    assert count_conflicts(corridor, valid).total == 0
    shared = [[[0, -1, 0], [2, -1, 0]], [[1, -1, 0], [1, -1, 0]]]
    c = count_conflicts(corridor, shared)
    assert (c.vertex, c.edge, c.invalid) == (1, 0, 0)
    assert "share node 'cell-1-0'" in c.first[0]
    assert count_conflicts(corridor, [[[1, -1, 0], [1, -1, 0]]]).vertex == 1  # at step 0 too
    teleport = [[[0, -1, 0]], [[2, -1, 0]]]  # 0 and 2 are not adjacent
    c = count_conflicts(corridor, teleport)
    assert (c.vertex, c.edge, c.invalid) == (0, 0, 1)
    assert "robot 0 moved from" in c.first[0]

    floor = long_edge_floor()  # a → b takes 3 steps
    ok = [[[0, -1, 0]], [[0, 1, 2]], [[0, 1, 1]], [[1, -1, 0]]]
    assert count_conflicts(floor, ok).total == 0
    bad_logs = {
        "one step over a 3-step edge": [[[0, -1, 0]], [[1, -1, 0]]],
        "entered with 1 step left": [[[0, -1, 0]], [[0, 1, 1]]],
        "arrived with 2 steps left": [[[0, -1, 0]], [[0, 1, 2]], [[1, -1, 0]]],
        "left does not count down": [[[0, -1, 0]], [[0, 1, 2]], [[0, 1, 2]]],
        "entered an edge that does not exist": [[[0, -1, 0]], [[0, 2, 2]]],
        "jumped to another edge": [[[0, -1, 0]], [[0, 1, 2]], [[3, 2, 1]]],
    }
    for name, bad in bad_logs.items():
        c = count_conflicts(floor, bad)
        assert (c.vertex, c.edge, c.invalid) == (0, 0, 1), name
    both_on = [[[0, -1, 0], [1, -1, 0]], [[0, 1, 2], [1, 0, 2]]]  # a → b and b → a at once
    c = count_conflicts(floor, both_on)
    assert (c.vertex, c.edge, c.invalid) == (0, 1, 0)
    following = [[[0, -1, 0], [3, -1, 0]], [[0, 1, 2], [0, -1, 0]], [[0, 1, 1], [0, 1, 2]]]
    c = count_conflicts(floor, following)  # the second enters a → b while the first is on it
    assert (c.vertex, c.edge, c.invalid) == (0, 1, 0)
    with pytest.raises(TrafficError, match="expected \\(steps, robots, 3\\)"):
        count_conflicts(floor, np.zeros((3, 2)))


# ----------------------------------------------------------------------------- 4. long edges


def test_long_edge__progress_and_follower_waits():
    nodes = [Node(f"n{i}", float(i), 0.0) for i in range(4)]
    edges = [Edge("n0", "n1", 1.0), Edge("n1", "n2", 3.0), Edge("n2", "n3", 1.0)]
    edges.append(Edge("n3", "n0", 1.0))  # a one-way ring: the follower has no other way
    floor = floor_of(Layout("one-way", nodes, edges))
    assert roads_of(floor).edge_steps[(1, 2)] == 3
    for seed in range(3):
        traffic = Traffic(floor, [1, 0], seed=seed)  # leader on n1 → n3, follower n0 → n2
        log = [traffic.position()]
        rows = []
        for _ in range(7):
            m = traffic.step([3, 2])
            log.append(traffic.position())
            rows.append((traffic.position().tolist(), m))
        (p1, m1), (p2, m2), (p3, m3), (p4, m4), (p5, m5), (p6, m6), _ = rows
        # the leader: on the edge with 2, then 1 step left, then on n2, then n3
        assert p1[0] == [1, 2, 2] and p2[0] == [1, 2, 1] and p3[0] == [2, -1, 0]
        assert p4[0] == [3, -1, 0]
        assert [m.moved[0] for m in (m1, m2, m3, m4)] == [True] * 4
        assert [m.arrived[0] for m in (m1, m2, m3, m4)] == [False, False, True, True]
        # the follower reaches n1 at once, then waits there while the leader is on the edge
        assert p1[1] == [1, -1, 0] and p2[1] == [1, -1, 0] and p3[1] == [1, -1, 0]
        assert m2.waited[1] and m3.waited[1] and not m2.moved[1] and not m3.moved[1]
        # … and enters the edge only once the leader has left its end node
        assert p4[1] == [1, 2, 2] and p5[1] == [1, 2, 1] and p6[1] == [2, -1, 0]
        assert m4.moved[1] and m5.moved[1] and m6.moved[1] and m6.arrived[1]
        log_a = np.asarray(log)
        assert all(on_edge(row, 1, 2) <= 1 for row in log_a)
        assert count_conflicts(floor, log_a).total == 0


def test_long_edge__no_robot_comes_the_other_way():
    floor = floor_of(ring_layout(7, long={1: 3.0}))  # r1–r2 takes 3 steps, the rest 1
    for seed in range(4):
        traffic, log, reached, _ = drive(floor, [1, 2], [2, 1], 30, seed=seed)
        assert reached.all(), seed
        assert traffic.node.tolist() == [2, 1]
        assert max(on_edge(row, 1, 2) for row in log) == 1  # the long edge was used …
        assert all(on_edge(row, 1, 2) <= 1 for row in log)  # … by one robot at a time
        assert count_conflicts(floor, log).total == 0


def test_long_edge__many_robots_on_a_ring_of_long_edges():
    floor = long_edge_floor()
    rng = np.random.default_rng(5)
    for _ in range(10):
        starts = rng.choice(4, size=2, replace=False)
        goals = rng.choice(4, size=2, replace=False)
        _, log, _, _ = drive(floor, starts.tolist(), goals.tolist(), 30, seed=int(rng.integers(9)))
        assert count_conflicts(floor, log).total == 0
        assert all(on_edge(row, 0, 1) <= 1 and on_edge(row, 2, 3) <= 1 for row in log)


# ----------------------------------------------------------------------------- 5. spurs

SPUR_PREFIXES = ("dock-", "inbound-", "park-", "charger-")
CORE_PREFIXES = ("main-", "north-", "west-", "east-", "aisle-")


def test_spurs__fleetbid_warehouse():
    floor = floor_of("fleetbid-warehouse")
    roads = roads_of(floor)
    ids = [n.id for n in floor.layout.nodes]
    for i, node_id in enumerate(ids):
        assert (roads.spur[i] >= 0) == node_id.startswith(SPUR_PREFIXES), node_id
        if node_id.startswith(CORE_PREFIXES):
            assert roads.spur[i] == -1, node_id
    assert int((roads.spur >= 0).sum()) == 6 * 2 + 4 * 2 + 6 + 7  # docks, inbound, chargers, parks
    assert len(roads.spur_exit) == 6 + 4 + 6 + 7
    assert (roads.spur[roads.spur_exit] == -1).all()
    index = floor.layout.index
    dock = roads.spur[index["dock-1"]]
    assert roads.spur[index["dock-1-stage"]] == dock
    assert ids[roads.spur_exit[dock]] == "main-04"  # the main corridor node at x = 7 m
    assert ids[roads.spur_exit[roads.spur[index["park-1"]]]] == "west-01"
    for s, exit_node in enumerate(roads.spur_exit.tolist()):  # each exit borders its spur
        members = set(np.flatnonzero(roads.spur == s).tolist())
        assert {v for v, _ in roads.neighbours(exit_node)} & members
    assert roads.park[floor.layout.station_nodes("park")].all()
    assert int(roads.park.sum()) == 7


def spur_floor(park: bool = False) -> Floor:
    """A two-way ring r0 … r5 and a dead-end spur r0 – s1 – s2 (s2 a park station if ``park``)."""
    station = Station("P", "park") if park else None
    extra = [Node("s1", 0.0, 1.0), Node("s2", 0.0, 2.0, station)]
    edges = [*two_way("r0", "s1"), *two_way("s1", "s2")]
    return floor_of(ring_layout(6, extra_nodes=extra, extra_edges=edges, map_id="spur"))


def test_spurs__hand_made_spur_found():
    floor = spur_floor()
    roads = roads_of(floor)
    assert roads.spur.tolist() == [-1] * 6 + [0, 0]
    assert roads.spur_exit.tolist() == [0]


def in_spur(row: np.ndarray, spur: np.ndarray) -> int:
    """Robots of a log row in a spur node, or on an edge touching one."""
    return int(
        sum(
            spur[int(r[0])] >= 0 or (r[1] >= 0 and spur[int(r[1])] >= 0)  # on an edge into it
            for r in row
        )
    )


def test_spurs__one_robot_inside_at_a_time():
    floor = spur_floor()
    spur = roads_of(floor).spur
    ix = floor.layout.index
    # robot 0 leaves the spur; robots 1 and 2 both have goals inside it
    starts = [ix["s2"], ix["r2"], ix["r4"]]
    goals = [ix["r3"], ix["s2"], ix["s1"]]
    for seed in range(4):
        traffic, log, reached, _ = drive(floor, starts, goals, 60, seed=seed, then_idle=True)
        assert reached.all(), seed
        assert count_conflicts(floor, log).total == 0
        counts = [in_spur(row, spur) for row in log]
        assert max(counts) == 1, counts  # the lock: never two robots in the spur
        # the two visitors were in the spur one after the other, never together
        inside = [[j for j in range(3) if spur[int(row[j, 0])] >= 0] for row in log]
        assert any(v == [1] for v in inside) and any(v == [2] for v in inside)
        # idle robots do not stay in the spur (no park station there): it ends empty
        assert (spur[traffic.node] == -1).all()


def test_spurs__idle_robot_stays_on_a_park_station_in_a_spur():
    for park, stays in ((True, True), (False, False)):
        floor = spur_floor(park=park)
        ix = floor.layout.index
        traffic, log, _, _ = drive(floor, [ix["s2"], ix["r3"]], [-1, -1], 10)
        assert (traffic.node[0] == ix["s2"]) == stays, park
        assert traffic.node[1] == ix["r3"]
        assert count_conflicts(floor, log).total == 0


def test_spurs__robot_waits_outside_an_occupied_spur():
    floor = spur_floor(park=True)
    ix = floor.layout.index
    # robot 0 is parked (idle) at s2: the spur is taken, robot 1 heading for s1 must wait
    traffic, log, reached, moves = drive(floor, [ix["s2"], ix["r2"]], [-1, ix["s1"]], 20)
    assert not reached[1]
    assert traffic.node.tolist() == [ix["s2"], ix["r0"]]
    assert moves[-1].waited[1]
    assert count_conflicts(floor, log).total == 0


def test_spurs__idle_robot_in_a_detached_part_stays():
    pair = [Node("y1", 10.0, 0.0), Node("y2", 11.0, 0.0)]
    ring = [Node(f"r{i}", float(i), 0.0) for i in range(4)]
    edges = two_way("y1", "y2") + [e for i in range(4) for e in two_way(f"r{i}", f"r{(i + 1) % 4}")]
    floor = floor_of(Layout("detached", pair + ring, edges))
    traffic, _, _, moves = drive(floor, [0, 2], [-1, -1], 4)  # robot 0 idle on y1
    assert not any(m.moved[0] for m in moves)
    assert traffic.node[0] == 0


def test_staging__idle_robots_wait_on_distinct_plain_core_spots():
    floor = floor_of("fleetbid-warehouse")
    roads = roads_of(floor)
    starts = floor.homes[:6].tolist()  # six robots on park stations
    traffic = Traffic(floor, starts, seed=0, staging=4)
    spots = traffic.spots.tolist()
    assert len(set(spots)) == 4
    assert all(floor.layout.nodes[s].station is None and roads.spur[s] == -1 for s in spots)
    log = [traffic.position()]
    for _ in range(150):
        traffic.step([-1] * 6)
        log.append(traffic.position())
    assert sorted(traffic.node[traffic.spot >= 0].tolist()) == sorted(spots)
    assert set(traffic.node[traffic.spot < 0].tolist()) <= set(starts)  # the rest stay parked
    assert count_conflicts(floor, np.asarray(log)).total == 0
    holder = int(np.flatnonzero(traffic.spot >= 0)[0])
    goal = [-1] * 6
    goal[holder] = int(floor.starts[0])
    traffic.step(goal)  # a task frees the robot's spot
    assert traffic.spot[holder] == -1
    assert Traffic(floor, starts).spots.size == 0  # no staging by default: idle robots stay


# ----------------------------------------------------------------------------- 6. unreachable


def unreachable_floor() -> Floor:
    """A ring r0 … r5, a node z with no edge at all, and a node x that r3 reaches one way."""
    extra = [Node("z", 10.0, 10.0), Node("x", 3.0, 3.0)]
    return floor_of(
        ring_layout(6, extra_nodes=extra, extra_edges=[Edge("r3", "x", 1.0)], map_id="trap")
    )


@pytest.mark.parametrize(
    ("start", "goal"),
    [("r0", "z"), ("x", "r1")],  # a goal in a disconnected part; a robot trapped in a dead end
)
def test_unreachable_goal__one_event_robot_stays_others_arrive(start: str, goal: str):
    floor = unreachable_floor()
    ix = floor.layout.index
    starts = [ix[start], ix["r1"], ix["r4"]]
    goals = [ix[goal], ix["r3"], ix["r5"]]
    traffic, log, reached, moves = drive(floor, starts, goals, 15)
    events = [e for m in moves for e in m.events]
    assert len(events) == 1
    assert (events[0].robot, events[0].kind) == (0, "unreachable")
    assert f"{start!r}" in events[0].detail and f"{goal!r}" in events[0].detail
    assert "robot 0" in events[0].detail
    assert moves[0].events == events  # reported at once, not again
    assert (log[:, 0, 0] == ix[start]).all() and (log[:, 0, 1] == -1).all()  # robot 0 stays
    assert not any(m.moved[0] or m.waited[0] for m in moves)
    assert reached[1:].all()
    assert traffic.node[1:].tolist() == [ix["r3"], ix["r5"]]
    assert count_conflicts(floor, log).total == 0


def test_unreachable_goal__a_reachable_goal_restarts_the_robot():
    floor = unreachable_floor()
    ix = floor.layout.index
    traffic = Traffic(floor, [ix["r0"]])
    assert [e.kind for e in traffic.step([ix["z"]]).events] == ["unreachable"]
    assert traffic.stopped[0]
    moves = traffic.step([ix["r1"]])
    assert not moves.events and not traffic.stopped[0]
    assert traffic.node[0] == ix["r1"]


def test_unreachable_goal__a_stopped_robot_in_the_way_is_not_pushed():
    """Robot 0 (stopped on r1) stands between robot 1 (on r0) and its goal r2 on the short way
    round the ring: robot 1 goes the long way, and robot 0 never leaves r1."""
    floor = unreachable_floor()
    ix = floor.layout.index
    starts = [ix["r1"], ix["r0"]]
    _traffic, log, reached, _moves = drive(floor, starts, [ix["z"], ix["r2"]], 12)
    assert (log[:, 0, 0] == ix["r1"]).all() and (log[:, 0, 1] == -1).all()
    assert reached[1]
    assert count_conflicts(floor, log).total == 0


def test_unreachable_goal__a_new_refused_goal_is_a_new_event():
    floor = unreachable_floor()
    ix = floor.layout.index
    traffic = Traffic(floor, [ix["x"]])
    assert len(traffic.step([ix["r1"]]).events) == 1
    assert not traffic.step([ix["r1"]]).events  # the same refused goal: reported once
    assert len(traffic.step([ix["z"]]).events) == 1  # another one: reported again


# ----------------------------------------------------------------------------- 7. bad input


def test_bad_input__two_robots_on_one_node():
    floor = floor_of("grid:3x3")
    with pytest.raises(TrafficError) as info:
        Traffic(floor, [0, 4, 4])
    assert isinstance(info.value, ConfigError)
    assert str(info.value).startswith("robot 2: ")
    assert "'cell-1-1'" in str(info.value) and "robot 1" in str(info.value)


def test_bad_input__wrong_lengths_and_nodes_out_of_range():
    floor = floor_of("grid:3x3")
    for nodes, robot in (([0, 9], 1), ([-1, 3], 0), ([2, 100, 5], 1)):
        with pytest.raises(TrafficError, match=rf"^robot {robot}: node .* is no node"):
            Traffic(floor, nodes)
    traffic = Traffic(floor, [0, 8])
    with pytest.raises(TrafficError, match=r"^goal: expected 2 goals, got 3"):
        traffic.step([1, 2, 3])
    with pytest.raises(TrafficError, match=r"^goal: expected 2 goals, got 1"):
        traffic.step([1])
    with pytest.raises(TrafficError, match=r"^goal\[1\]: node 9 is no node"):
        traffic.step([1, 9])
    with pytest.raises(TrafficError, match=r"^loaded: expected 2 flags, got 1"):
        traffic.step([1, 7], loaded=[True])
    assert traffic.node.tolist() == [0, 8] and traffic.t == 0  # nothing moved


def test_bad_input__negative_goal_other_than_idle_is_refused():
    traffic = Traffic(floor_of("grid:3x3"), [0, 8])
    with pytest.raises(TrafficError):
        traffic.step([-2, 0])


def test_bad_input__the_callers_start_array_is_not_moved():
    starts = np.array([0, 2], dtype=np.int64)
    traffic = Traffic(floor_of("grid:3x1"), starts)
    traffic.step([2, 0])
    assert traffic.node.tolist() != [0, 2]  # somebody moved …
    assert starts.tolist() == [0, 2]  # … but not the caller's array


# ----------------------------------------------------------------------------- 8. determinism


def mapd_log(seed: int, steps: int = 200, robots: int = 50) -> tuple[np.ndarray, int]:
    floor = floor_of("mapd-warehouse")
    rng = np.random.default_rng(2024)
    n = floor.num_nodes
    starts = rng.choice(n, size=robots, replace=False)
    goal = rng.choice(n, size=robots, replace=False)
    traffic = Traffic(floor, starts, seed=seed)
    log = [traffic.position()]
    arrivals = 0
    for _ in range(steps):
        traffic.step(goal)
        log.append(traffic.position())
        here = np.flatnonzero((traffic.next < 0) & (traffic.node == goal))
        arrivals += here.size
        goal[here] = rng.integers(0, n, size=here.size)
    return np.asarray(log), arrivals


def test_determinism__same_seed_same_log_on_mapd_warehouse():
    log_a, arrivals = mapd_log(seed=7)
    log_b, _ = mapd_log(seed=7)
    assert log_a.shape == (201, 50, 3)
    np.testing.assert_array_equal(log_a, log_b)
    assert arrivals >= 50  # the fleet did move and reach goals
    assert count_conflicts(floor_of("mapd-warehouse"), log_a).total == 0
    log_c, _ = mapd_log(seed=8, steps=60)
    assert not np.array_equal(log_a[:61], log_c)  # the seed breaks ties: it matters


# ----------------------------------------------------------------------------- 9. property


def largest_part(rows: list[str]) -> list[str]:
    """``rows`` with every free cell outside the largest 4-connected part blocked."""
    h, w = len(rows), len(rows[0])
    free = {(x, y) for y in range(h) for x in range(w) if rows[y][x] == "."}
    best: set[tuple[int, int]] = set()
    seen: set[tuple[int, int]] = set()
    for cell in sorted(free):
        if cell in seen:
            continue
        part = {cell}
        todo = [cell]
        seen.add(cell)
        while todo:
            x, y = todo.pop()
            for nxt in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
                if nxt in free and nxt not in seen:
                    seen.add(nxt)
                    part.add(nxt)
                    todo.append(nxt)
        if len(part) > len(best):
            best = part
    return ["".join("." if (x, y) in best else "@" for x in range(w)) for y in range(h)]


@st.composite
def random_grids(draw: st.DrawFn) -> tuple[list[str], list[int], int]:
    w = draw(st.integers(4, 9))
    h = draw(st.integers(4, 9))
    percent = draw(st.integers(0, 25))
    cells = draw(st.lists(st.integers(0, 99), min_size=w * h, max_size=w * h))
    rows = ["".join("@" if cells[y * w + x] < percent else "." for x in range(w)) for y in range(h)]
    assume(any("." in r for r in rows))
    rows = largest_part(rows)
    n = sum(r.count(".") for r in rows)
    assume(n >= 6)
    robots = draw(st.integers(2, min(12, n // 3)))
    starts = draw(st.permutations(range(n)))[:robots]
    return rows, starts, draw(st.integers(0, 2**16))


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(random_grids())
def test_property__random_grids_never_conflict(case: tuple[list[str], list[int], int]):
    rows, starts, seed = case
    floor = floor_of(build_layout(rows, map_id="random"))
    n = floor.num_nodes
    rng = np.random.default_rng(seed)
    goal = rng.integers(0, n, size=len(starts))
    traffic = Traffic(floor, starts, seed=seed)
    log = [traffic.position()]
    reached = np.zeros(len(starts), dtype=bool)
    for _ in range(150):
        moves = traffic.step(goal)
        assert not moves.events  # one connected part: every goal is reachable
        log.append(traffic.position())
        here = (traffic.next < 0) & (traffic.node == goal)
        reached |= here
        goal[here] = rng.integers(0, n, size=int(here.sum()))
    conflicts = count_conflicts(floor, np.asarray(log))
    assert conflicts.total == 0, (rows, conflicts.first)
    complete = (roads_of(floor).spur == -1).all() and not has_articulation_point(
        n, undirected(floor)
    )
    event("complete floor: liveness checked" if complete else "spurs or cut nodes: safety only")
    if complete:
        assert reached.all(), (rows, starts, reached)


def test_helpers__articulation_points():
    assert not has_articulation_point(4, [{1, 3}, {0, 2}, {1, 3}, {0, 2}])  # a 4-cycle
    assert has_articulation_point(3, [{1}, {0, 2}, {1}])  # a path
    bowtie = [{1, 2}, {0, 2}, {0, 1, 3, 4}, {2, 4}, {2, 3}]  # two triangles sharing node 2
    assert has_articulation_point(5, bowtie)
    assert largest_part(["..@.", "@@@.", "...."]) == ["@@@.", "@@@.", "...."]
