"""The reference simulator with traffic on (SPEC §10): the grid as a layout, distinct starts,
episodes that complete every task with no conflict on the grid and the shipped warehouses,
traffic off unchanged, too many robots refused, and the MAPD benchmark's instances and runs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.dispatchers import get_dispatcher
from fleetbid.core.floor import floor_of
from fleetbid.core.traffic import TrafficError, count_conflicts
from fleetbid.experiments.evaluate import DISPATCH_STREAM, run_episode
from fleetbid.experiments.mapd import MapdSetup, mapd_instance, run_mapd
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig


def same_metrics(a: dict[str, float], b: dict[str, float]) -> bool:
    """Equal keys and values, NaN equal to NaN."""
    if a.keys() != b.keys():
        return False
    return all((math.isnan(a[k]) and math.isnan(b[k])) or a[k] == b[k] for k in a)


def moves_in(positions: np.ndarray) -> np.ndarray:
    """``(A,)``: the steps at which each robot's position (node, next, left) changed."""
    return (positions[1:] != positions[:-1]).any(axis=2).sum(axis=0)


# ----------------------------------------------------------------------------- a. the grid


def test_config__traffic_on_the_grid_is_the_grid_layout():
    cfg = EnvConfig(traffic=True)
    assert cfg.layout == "grid:10x10" and cfg.grid == (10, 10)
    assert cfg.floor is not None and cfg.floor.num_nodes == 100
    assert cfg.run_name == "grid:10x10_4A20T_K5_N0_traffic"
    assert EnvConfig(traffic=True, width=6, height=4).layout == "grid:6x4"
    assert EnvConfig(layout="grid:7x5", traffic=True).grid == (7, 5)
    off = EnvConfig(layout="grid:10x10")
    assert off.layout is None and off.floor is None  # traffic off: the report's grid itself
    with pytest.raises(ConfigError, match=r"^traffic: "):
        EnvConfig(traffic="yes")  # type: ignore[arg-type]


def test_generate__distinct_start_nodes_with_traffic():
    cfg = EnvConfig(traffic=True, num_agents=30, num_tasks=10)
    for seed in range(3):
        for episode in range(3):
            inst = generate(cfg, seed, episode)
            assert inst.agent_pos.shape == (30, 1)
            assert len(set(inst.agent_pos[:, 0].tolist())) == 30
            assert ((inst.agent_pos >= 0) & (inst.agent_pos < 100)).all()


def test_grid_episode__hungarian_completes_every_task_without_conflict():
    cfg = EnvConfig(traffic=True, num_agents=8, num_tasks=40)
    inst = generate(cfg, 0, 0)
    starts = inst.agent_pos[:, 0].copy()
    sim = run_episode(inst, cfg, "hungarian", 0, 0)
    m = reference_metrics(sim)
    assert m["completed"] == 40 and m["truncated"] == 0
    assert m["conflicts"] == 0
    assert "wait_steps_mean" in m
    assert m["wait_steps_mean"] == sim.wait_steps / 40 and m["wait_steps_mean"] >= 0
    positions = np.asarray(sim.positions)
    assert positions.shape == (sim.t + 1, 8, 3)
    np.testing.assert_array_equal(positions[0, :, 0], starts)
    assert count_conflicts(sim.floor, positions).total == 0
    # a robot pays a move exactly when its position changes; waiting is free
    assert [a.distance for a in sim.agents] == moves_in(positions).tolist()
    assert len(sim.plan_seconds) == sim.t
    assert sim.events == []


@pytest.mark.parametrize(
    "cfg",
    [
        EnvConfig(num_agents=6, num_tasks=30),
        EnvConfig(layout="fleetbid-warehouse", num_agents=6, num_tasks=30),
    ],
    ids=["grid", "fleetbid-warehouse"],
)
def test_traffic_off__metrics_unchanged(cfg: EnvConfig):
    assert not cfg.traffic
    seed, episode = 11, 2
    inst = generate(cfg, seed, episode)
    sim = run_episode(inst, cfg, "hungarian", seed, episode)
    m = reference_metrics(sim)
    assert "wait_steps_mean" not in m and "conflicts" not in m
    assert sim.traffic is None and sim.positions == [] and sim.wait_steps == 0
    # the same episode through a simulator built without the traffic keyword at all
    bidder = get_dispatcher("hungarian")
    rng = np.random.default_rng([seed, episode, DISPATCH_STREAM])
    plain = ReferenceSim(inst, cfg.lookahead, cfg.queue, cfg.horizon)
    plain.run(lambda view: bidder(view, rng))
    assert same_metrics(m, reference_metrics(plain))
    assert [t.complete for t in sim.tasks] == [t.complete for t in plain.tasks]
    assert [t.agent for t in sim.tasks] == [t.agent for t in plain.tasks]


def test_traffic_on_and_off__same_instance_both_complete():
    on = EnvConfig(traffic=True, num_agents=6, num_tasks=30)
    off = EnvConfig(layout="grid:10x10", num_agents=6, num_tasks=30)
    inst_on = generate(on, 4, 0)
    m_on = reference_metrics(run_episode(inst_on, on, "greedy", 4, 0))
    m_off = reference_metrics(run_episode(generate(off, 4, 0), off, "greedy", 4, 0))
    assert m_on["completed"] == m_off["completed"] == 30
    assert m_on["conflicts"] == 0
    assert "wait_steps_mean" in m_on and "wait_steps_mean" not in m_off


def test_traffic_episode__leaves_the_instance_unchanged():
    cfg = EnvConfig(traffic=True, num_agents=8, num_tasks=20)
    inst = generate(cfg, 0, 0)
    before = inst.agent_pos.copy()
    first = reference_metrics(run_episode(inst, cfg, "greedy", 0, 0))
    np.testing.assert_array_equal(inst.agent_pos, before)
    again = reference_metrics(run_episode(inst, cfg, "greedy", 0, 0))  # same instance again
    assert same_metrics(first, again)


# ----------------------------------------------------------------------------- b. warehouses


@pytest.mark.parametrize("layout", ["fleetbid-warehouse", "mapd-warehouse"])
def test_warehouse_episode__greedy_completes_every_task_without_conflict(layout: str):
    cfg = EnvConfig(layout=layout, traffic=True, num_agents=30, num_tasks=150)
    inst = generate(cfg, 1, 0)
    assert len(set(inst.agent_pos[:, 0].tolist())) == 30
    sim = run_episode(inst, cfg, "greedy", 1, 0)
    m = reference_metrics(sim)
    assert m["completed"] == 150 and m["truncated"] == 0
    assert m["conflicts"] == 0
    assert math.isfinite(m["wait_steps_mean"]) and m["wait_steps_mean"] >= 0
    positions = np.asarray(sim.positions)
    assert positions.shape == (sim.t + 1, 30, 3) and sim.t == m["steps"]
    floor = floor_of(layout)
    assert count_conflicts(floor, positions).total == 0
    assert [a.distance for a in sim.agents] == moves_in(positions).tolist()
    assert sim.events == []
    if layout == "fleetbid-warehouse":  # edges of several steps were driven
        assert (positions[:, :, 2] >= 2).any()


# ----------------------------------------------------------------------------- c. too many


def test_too_many_robots__refused_naming_agents():
    cfg = EnvConfig(layout="grid:3x3", traffic=True, num_agents=10, num_tasks=5)
    with pytest.raises(ConfigError) as info:
        generate(cfg, 0, 0)
    assert info.value.field == "agents"
    assert str(info.value).startswith("agents: 10 robots do not fit on the 9 nodes")
    full = generate(cfg.with_(num_agents=9), 0, 0)  # exactly one robot per node fits
    assert sorted(full.agent_pos[:, 0].tolist()) == list(range(9))
    off = generate(EnvConfig(layout="fleetbid-warehouse", num_agents=300, num_tasks=5), 0, 0)
    assert off.num_agents == 300  # traffic off: robots may share nodes


def test_shared_start_node__refused_by_the_simulator():
    cfg = EnvConfig(traffic=True, num_agents=3, num_tasks=5)
    inst = generate(cfg, 0, 0)
    pos = inst.agent_pos.copy()
    pos[2] = pos[0]
    shared = dataclasses.replace(inst, agent_pos=pos)
    with pytest.raises(TrafficError, match=r"^robot 2: stands on node"):
        ReferenceSim(shared, 5, 0, 100, traffic=True)
    with pytest.raises(ValueError, match="traffic: needs a layout"):
        ReferenceSim(generate(EnvConfig(), 0, 0), 5, 0, 100, traffic=True)


# ----------------------------------------------------------------------------- d. MAPD


@pytest.fixture(scope="module")
def mapd_floor():
    return floor_of("mapd-warehouse")


def test_mapd__task_arrivals(mapd_floor):
    one = mapd_instance(mapd_floor, agents=10, tasks=40, task_frequency=1.0, seed=3)
    assert one.task_create.tolist() == list(range(40))
    two = mapd_instance(mapd_floor, agents=10, tasks=40, task_frequency=2.0, seed=3)
    assert two.task_create.tolist() == [t for t in range(20) for _ in range(2)]
    half = mapd_instance(mapd_floor, agents=10, tasks=400, task_frequency=0.5, seed=3)
    create = half.task_create
    assert create[0] >= 0 and (np.diff(create) >= 1).all()  # at most one per step, in order
    rate = 400 / (int(create[-1]) + 1)
    assert 0.4 < rate < 0.6, rate
    again = mapd_instance(mapd_floor, agents=10, tasks=400, task_frequency=0.5, seed=3)
    np.testing.assert_array_equal(create, again.task_create)  # seeded
    other = mapd_instance(mapd_floor, agents=10, tasks=400, task_frequency=0.5, seed=4)
    assert not np.array_equal(create, other.task_create)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match=r"^task_frequency: "):
            mapd_instance(mapd_floor, agents=10, tasks=5, task_frequency=bad)


def test_mapd__tasks_and_robots(mapd_floor):
    floor = mapd_floor
    inst = mapd_instance(floor, agents=20, tasks=300, seed=5)
    start, end = inst.task_start[:, 0], inst.task_end[:, 0]
    assert np.isin(start, floor.starts).all() and np.isin(end, floor.ends).all()
    assert (start != end).all()
    assert (inst.task_ability == 0).all() and (inst.agent_ability == 0).all()
    assert len(np.unique(start)) > 50  # drawn over the pickups, not a few of them
    homes = set(floor.homes.tolist())
    assert len(homes) == 50
    for agents in (1, 20, 50):
        robots = mapd_instance(floor, agents=agents, tasks=5, seed=agents).agent_pos[:, 0]
        assert len(set(robots.tolist())) == agents
        assert set(robots.tolist()) <= homes  # all on endpoints (park stations)
    robots = mapd_instance(floor, agents=60, tasks=5, seed=1).agent_pos[:, 0].tolist()
    assert len(set(robots)) == 60
    assert homes <= set(robots)  # every endpoint taken, the rest on further free cells
    extra = set(robots) - homes
    assert len(extra) == 10
    assert not extra & (set(floor.starts.tolist()) | set(floor.ends.tolist()))  # no task cell
    with pytest.raises(ConfigError, match=r"^agents: "):
        mapd_instance(floor, agents=0)
    with pytest.raises(ConfigError, match=r"^tasks: "):
        mapd_instance(floor, agents=5, tasks=0)


def test_mapd__run_completes_without_conflict(mapd_floor):
    out = run_mapd(MapdSetup(mapd_floor, agents=20, tasks=100))
    assert out["completed"] == 100 and not out["truncated"]
    assert out["conflicts"] == 0 and out["events"] == 0
    for key in ("plan_ms", "dispatch_ms", "step_ms"):
        times = out[key]
        assert set(times) == {"median", "p99", "max"}
        assert 0 <= times["median"] <= times["p99"] <= times["max"]
    assert out["makespan"] <= out["steps"]
    assert out["throughput"] == pytest.approx(1000 * 100 / out["steps"])
    assert out["config"]["agents"] == 20 and out["config"]["layout"] == "mapd-warehouse"
