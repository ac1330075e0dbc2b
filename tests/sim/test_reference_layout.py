"""The reference simulator, the generator, scenario files and the dispatchers on floor layouts
(SPEC §10, traffic off).

The grid world seen as a layout must give the grid's numbers exactly (same tie rule, same
travel times); on real floors edges take several steps, one-way lanes force detours, and tasks
come from the stations.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from fleetbid.cli import main
from fleetbid.contracts.errors import ConfigError
from fleetbid.core.dispatchers import DISPATCHERS, get_dispatcher
from fleetbid.core.floor import Floor, floor_of
from fleetbid.core.layout import Edge, Layout, Node, Station
from fleetbid.core.observation import observe
from fleetbid.experiments.bound import lower_bound, solve_offline
from fleetbid.sim.generator import generate, instance_from_scenario, scenario_config
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import COMPLETE_REWARD, MOVE_COST, TEAM_REWARD, ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance


def as_nodes(inst: Instance) -> Instance:
    """A grid instance on the ``grid:WxH`` layout: cell (x, y) is node ``y·W + x``."""
    w = inst.width

    def node(cells: np.ndarray) -> np.ndarray:
        return (cells[:, 1] * w + cells[:, 0]).reshape(-1, 1)

    return dataclasses.replace(
        inst,
        agent_pos=node(inst.agent_pos),
        task_start=node(inst.task_start),
        task_end=node(inst.task_end),
        floor=floor_of(f"grid:{inst.width}x{inst.height}"),
    )


def run(inst: Instance, name: str, k: int, n: int, horizon: int) -> ReferenceSim:
    sim = ReferenceSim(inst, k, n, horizon)
    dispatcher = get_dispatcher(name)
    rng = np.random.default_rng(7)
    sim.run(lambda v: dispatcher(v, rng))
    return sim


@pytest.mark.parametrize("name", sorted(DISPATCHERS))
@pytest.mark.parametrize(("grid", "agents", "k", "n"), [((10, 10), 4, 5, 0), ((7, 12), 6, 3, 2)])
def test_grid_as_a_layout__same_steps_and_metrics_as_the_grid(name, grid, agents, k, n):
    cfg = EnvConfig(width=grid[0], height=grid[1], num_agents=agents, num_tasks=25)
    for seed in range(3):
        inst = generate(cfg, seed)
        cells, nodes = ReferenceSim(inst, k, n, cfg.horizon), None
        nodes = ReferenceSim(as_nodes(inst), k, n, cfg.horizon)
        dispatcher = get_dispatcher(name)
        rngs = np.random.default_rng(seed), np.random.default_rng(seed)
        while not cells.done:
            views = cells.view(), nodes.view()
            np.testing.assert_array_equal(observe(views[0]), observe(views[1]))
            np.testing.assert_array_equal(
                views[0].distance_to_start(), views[1].distance_to_start()
            )
            bids = [dispatcher(v, r) for v, r in zip(views, rngs, strict=True)]
            np.testing.assert_array_equal(bids[0], bids[1])
            cells.step(bids[0])
            nodes.step(bids[1])
            where = [a.pos[1] * grid[0] + a.pos[0] for a in cells.agents]
            assert [a.pos[0] for a in nodes.agents] == where, f"seed {seed} t {cells.t}"
        assert nodes.done
        assert reference_metrics(cells) == reference_metrics(nodes)


def hall() -> Floor:
    """a →(3 m) b →(2 m) c, c →(4 m) a one way only; b → a back; a pickup at b, a drop at c."""
    nodes = [
        Node("a", 0.0, 0.0, Station("home", "park")),
        Node("b", 3.0, 0.0, Station("P", "pickup")),
        Node("c", 3.0, 2.0, Station("D", "drop")),
    ]
    edges = [Edge("a", "b"), Edge("b", "a"), Edge("b", "c"), Edge("c", "a", length=4.0)]
    return Floor.from_layout(Layout("hall", nodes, edges))


def one_task(floor: Floor, agent: int, start: int, end: int, deadline: int = 100) -> Instance:
    return Instance(
        width=0,
        height=0,
        agent_pos=np.array([[agent]]),
        agent_ability=np.array([0]),
        task_id=np.array([0]),
        task_start=np.array([[start]]),
        task_end=np.array([[end]]),
        task_create=np.array([0]),
        task_deadline=np.array([deadline]),
        task_ability=np.array([0]),
        floor=floor,
    )


def test_multi_step_edges__pickup_and_completion_when_the_node_is_reached():
    f = hall()
    sim = ReferenceSim(one_task(f, 0, 1, 2, deadline=4), 1, 0, 50)
    trace = []
    while not sim.done:
        sim.step(np.array([[10]]))
        a = sim.agents[0]
        trace.append((sim.t, a.pos[0], a.next, a.left))
    # 3 steps a → b (on the edge after steps 1 and 2), pickup at t = 3, 2 steps b → c
    assert trace == [(1, 0, 1, 2), (2, 0, 1, 1), (3, 1, -1, 0), (4, 1, 2, 1), (5, 2, -1, 0)]
    task = sim.tasks[0]
    assert (task.assign, task.pickup, task.complete) == (0, 3, 5)
    assert sim.distance == 5 == f.travel[0, 1] + f.travel[1, 2]
    late = -60.0  # complete 5 > deadline 4
    assert sim.reward[0] == 5 * MOVE_COST + COMPLETE_REWARD + late + TEAM_REWARD
    m = reference_metrics(sim)
    assert m["norm_distance"] == 5 / 2 and m["delay_mean"] == 1.0
    assert m["throughput"] == 1000 / 5 and m["service_time"] == m["leadtime_mean"] == 5.0


def test_one_way_lane__the_route_back_takes_the_long_way():
    f = hall()
    # from c to b: no edge c → b; the only route is c → a (4 steps) → b (3 steps)
    assert f.route(2, 1) == [2, 0, 1] and f.travel[2, 1] == 7
    sim = ReferenceSim(one_task(f, 2, 1, 2), 1, 0, 50)
    while not sim.done:
        sim.step(np.array([[10]]))
    assert sim.tasks[0].pickup == 7 and sim.tasks[0].complete == 9


def test_max_speed__a_slow_edge_takes_longer_for_a_fast_robot():
    nodes = [Node("a", 0.0, 0.0), Node("b", 4.0, 0.0)]
    lay = Layout("slow", nodes, [Edge("a", "b", max_speed=0.5), Edge("b", "a")])
    assert Floor.from_layout(lay, 1.0).travel[0, 1] == 8  # 4 m at 0.5 m/s, 1 step = 1 m at 1 m/s
    assert Floor.from_layout(lay, 1.0).travel[1, 0] == 4
    assert Floor.from_layout(lay, 0.5).travel[0, 1] == 4  # at its own speed: 1 step per metre


@pytest.mark.parametrize("layout", ["fleetbid-warehouse", "mapd-warehouse"])
def test_generator_on_a_layout__tasks_at_stations_robots_on_parking(layout):
    cfg = EnvConfig(layout=layout, num_agents=6, num_tasks=80)
    f = cfg.floor
    assert f is not None
    inst = generate(cfg, 3, 2)
    lay = f.layout
    kinds = {i: lay.nodes[i].station.kind for i in lay.stations.values()}
    assert inst.agent_pos.shape == (6, 1) and inst.task_start.shape == (80, 1)
    assert {kinds[int(p)] for p in inst.agent_pos[:, 0]} == {"park"}
    assert len(set(inst.agent_pos[:, 0].tolist())) == 6  # one robot per parking spot
    assert {kinds[int(s)] for s in inst.task_start[:, 0]} <= {"pickup", "both"}
    assert {kinds[int(e)] for e in inst.task_end[:, 0]} <= {"drop", "both"}
    assert (inst.task_start != inst.task_end).all()
    slack = inst.task_deadline - inst.task_create - inst.task_lengths()
    assert slack.min() >= cfg.slack_min and slack.max() <= cfg.slack_max
    again = generate(cfg, 3, 2)
    assert (again.task_start == inst.task_start).all() and (again.agent_pos == inst.agent_pos).all()
    other = generate(cfg, 3, 3)
    assert not (other.task_start == inst.task_start).all()
    assert inst.name == f"{f.map_id}_6A80T_K5_N0"


def test_grid_layout_name__is_the_report_grid_itself():
    assert EnvConfig(layout="grid:10x10") == EnvConfig()
    assert EnvConfig(layout="grid:12x8").grid == (12, 8)
    a, b = generate(EnvConfig(layout="grid:10x10"), 5), generate(EnvConfig(), 5)
    assert (a.task_start == b.task_start).all() and a.floor is None


@pytest.mark.parametrize("layout", ["fleetbid-warehouse", "mapd-warehouse"])
def test_dispatchers_on_a_layout__every_task_done_and_travel_above_the_bound(layout):
    cfg = EnvConfig(layout=layout, num_agents=8, num_tasks=30)
    inst = generate(cfg, 1)
    lower = lower_bound(inst)
    results = {}
    for name in ("hungarian", "greedy", "auction", "fifo"):
        sim = run(inst, name, 5, 0, cfg.horizon)
        m = reference_metrics(sim)
        assert m["completed"] == 30 and not m["truncated"], name
        assert sim.distance >= lower.travel_lb, name
        results[name] = m
    # travel times, not straight lines: the nearest robot by travel time wins
    assert results["hungarian"]["norm_distance"] <= results["fifo"]["norm_distance"]
    upper = solve_offline(inst, time_limit_s=1.0)
    assert lower.travel_lb <= upper.travel


def test_dispatchers_see_travel_times_not_straight_lines():
    f = hall()
    # robot 0 stands at c (straight line to b: 2 m, but 7 steps round the one-way loop), robot 1
    # at a (3 m, 3 steps): the task at b goes to robot 1
    inst = dataclasses.replace(
        one_task(f, 2, 1, 2), agent_pos=np.array([[2], [0]]), agent_ability=np.array([0, 0])
    )
    view = ReferenceSim(inst, 1, 0, 50).view()
    assert view.distance_to_start()[:, 0].tolist() == [7, 3]
    for name in ("greedy", "hungarian", "auction"):
        bids = get_dispatcher(name)(view, np.random.default_rng(0))
        assert bids[1, 0] > bids[0, 0], name


def scenario(**changes):
    """Two robots on parking spots, two tasks from rack pickups to outbound docks (station
    names of the shipped fleetbid warehouse)."""
    data = {
        "layout": "fleetbid-warehouse",
        "agents": [{"node": "park-1", "ability": 1}, {"node": "park-2", "ability": 0}],
        "tasks": [
            {"id": 5, "start": "rack-01-1", "end": "outbound-1", "create": 0, "deadline": 200},
            {"id": 2, "start": "rack-01-3", "end": "outbound-2", "create": 0, "deadline": 300},
        ],
    }
    data.update(changes)
    return data


def test_scenario_on_a_layout__stations_and_node_ids(tmp_path):
    f = floor_of("fleetbid-warehouse")
    lay = f.layout
    data = scenario()
    data["agents"][1]["node"] = lay.nodes[lay.stations["park-2"]].id  # by node id
    data["tasks"][1]["end"] = lay.nodes[lay.stations["outbound-2"]].id
    inst = instance_from_scenario(data, "mine")
    assert inst.floor is f and inst.task_id.tolist() == [2, 5]  # queue order: create, then id
    assert inst.agent_pos[:, 0].tolist() == [lay.stations["park-1"], lay.stations["park-2"]]
    assert inst.task_end[:, 0].tolist() == [lay.stations["outbound-2"], lay.stations["outbound-1"]]
    back = inst.to_scenario()
    assert back["layout"] == "fleetbid-warehouse"
    again = instance_from_scenario(json.loads(json.dumps(back)), "again")
    assert (again.task_start == inst.task_start).all() and (again.agent_pos == inst.agent_pos).all()
    cfg = scenario_config(inst, 3, 1)
    assert cfg.floor is f and cfg.num_agents == 2


@pytest.mark.parametrize(
    ("edit", "field", "needle"),
    [
        (lambda d: d["tasks"][0].update(start="nowhere"), "tasks[0].start", "no station or node"),
        (lambda d: d["agents"][1].update(node=3), "agents[1].node", "station name or node id"),
        (lambda d: d.update(layout="no-such-floor"), "layout: no-such-floor", "not a layout"),
        (lambda d: d["tasks"][1].update(end=d["tasks"][1]["start"]), "tasks[1].end", "equals"),
        (lambda d: d.update(speed=0), "speed", "positive"),
        (lambda d: d["tasks"][0].update(start="charger-1"), "tasks[0].start", "not a pickup"),
        (lambda d: d["tasks"][1].update(end="rack-02-1"), "tasks[1].end", "not a drop"),
    ],
)
def test_scenario_on_a_layout__bad_input_names_the_field(edit, field, needle):
    data = scenario()
    instance_from_scenario(json.loads(json.dumps(data)))  # the unedited one is fine
    edit(data)
    with pytest.raises(ConfigError) as err:
        instance_from_scenario(data)
    assert err.value.field == field and needle in err.value.reason


def test_scenario_on_a_layout__a_robot_with_no_route_to_a_task_is_refused(tmp_path):
    """A valid layout has routes between all its pickup and drop stations; a robot placed in a
    dead end (node x, one way in) cannot reach any: the task it could never serve is named."""
    path = tmp_path / "dead-end.json"
    path.write_text(
        json.dumps(
            {
                "format": "fleetbid-layout",
                "version": 1,
                "map_id": "dead-end",
                "nodes": [
                    {"id": "a", "x": 0, "y": 0, "station": {"name": "P", "kind": "both"}},
                    {"id": "b", "x": 1, "y": 0, "station": {"name": "D", "kind": "both"}},
                    {"id": "x", "x": 5, "y": 0},
                ],
                "edges": [
                    {"from": "a", "to": "b", "two_way": True},
                    {"from": "b", "to": "x"},
                ],
            }
        )
    )
    data = {
        "layout": str(path),
        "agents": [{"node": "a", "ability": 0}, {"node": "x", "ability": 0}],
        "tasks": [{"id": 0, "start": "P", "end": "D", "create": 0, "deadline": 9}],
    }
    with pytest.raises(ConfigError) as err:
        instance_from_scenario(data)
    assert err.value.field == "tasks[0].start"
    assert err.value.reason == "agents[1] has no route to 'P'"
    data["agents"].pop()
    assert instance_from_scenario(data).task_start[0, 0] == 0


def test_cli_evaluate_on_a_layout__json_with_the_new_metrics(capsys):
    code = main(
        [
            "evaluate", "--layout", "fleetbid-warehouse", "--agents", "6", "--tasks", "15",
            "--episodes", "2", "--seed", "4", "-d", "hungarian,greedy", "--json",
        ]
    )  # fmt: skip
    assert code == 0
    obj = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert obj["scenario"] == "fleetbid-warehouse_6A15T_K5_N0"
    for res in obj["results"]:
        m = res["metrics"]
        assert m["completed"] == 15 and m["throughput"] > 0
        assert m["service_time"] == m["leadtime_mean"]


def test_cli_evaluate_on_a_broken_layout__exit_2_one_line(tmp_path, capsys):
    path = tmp_path / "broken.json"
    path.write_text(
        json.dumps(
            {
                "format": "fleetbid-layout",
                "version": 1,
                "map_id": "broken",
                "nodes": [{"id": "a", "x": 0, "y": 0}, {"id": "b", "x": 1, "y": 0}],
                "edges": [{"from": "a", "to": "ghost"}],
            }
        )
    )
    code = main(["evaluate", "--layout", str(path), "--episodes", "1"])
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--layout" in lines[0] and "'ghost'" in lines[0], lines
