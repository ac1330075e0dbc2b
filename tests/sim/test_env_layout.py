"""The JAX simulator on floor layouts (SPEC §10, traffic off) against the reference, step by step.

Layouts: the shipped ``fleetbid-warehouse`` (edges of several steps, one-way lanes) and
``mapd-warehouse`` (635 nodes), ``grid:10x10`` built as a floor, two hand-built floors (a
one-way loop with multi-step and slow edges, one-way aisles joined by two-way cross-aisles) and
Hypothesis's random small floors. After every step the JAX state and the reference agree on
the clock, flags, every robot (node, edge progress, current task, loaded, individual queue,
distance, reward), every task (assign, pickup, complete, winner, winner's node), the global
queue and the look-ahead set, the auction view (with its floor), the observation and the
hand-made auction bid; then on the §4 metrics. Layouts padded to one node count share one
compiled program: every jitted function traces once per shape.
"""

from __future__ import annotations

import collections
import itertools
import math
from dataclasses import dataclass, replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetbid.core.dispatchers import auction_bids
from fleetbid.core.floor import Floor, floor_of
from fleetbid.core.layout import Edge, Layout, Node, Station
from fleetbid.core.observation import observe
from fleetbid.sim import env
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance

# the last test reads what the side-by-side tests recorded: one worker, in file order
pytestmark = pytest.mark.xdist_group("sim-env-layout")

SMALL = env.EnvShape(6, 24, 4, 2, num_nodes=272)  # fleetbid-warehouse (259), grid:10x10, hand-built
LARGE = env.EnvShape(12, 30, 5, 1, num_nodes=640)  # mapd-warehouse (635)
TRACES: collections.Counter[tuple[str, env.EnvShape]] = collections.Counter()
LAYOUTS: collections.defaultdict[env.EnvShape, set[str]] = collections.defaultdict(set)
ON_EDGE: collections.Counter[str] = collections.Counter()  # layout -> most steps left seen


def counted(name: str, fn: Any) -> Any:
    """``jax.jit(fn)`` counting its traces per shape (a Python side effect of tracing)."""

    def traced(*args: Any) -> Any:
        arg = args[1] if name == "reset" else args[-1]
        TRACES[name, arg.params.shape if name != "reset" else arg.shape] += 1
        return fn(*args)

    return jax.jit(traced)


reset = counted("reset", env.reset)
step = counted("step", lambda b, s: env.step(s, b))
observe_jax = counted("observe", env.observe)
view_jax = counted("view", env.view)
bid_jax = counted("auction_policy", lambda s: env.auction_policy(jax.random.key(0), env.view(s)))


# --------------------------------------------------------------------------- floors and episodes


def loop_floor() -> Floor:
    """A one-way loop of six nodes with edges of 1 to 3 steps, and a slow two-way chord."""
    pts = {"a": (0, 0), "b": (1, 0), "c": (3, 0), "d": (3, 3), "e": (1, 3), "f": (0, 3)}
    kinds = {"a": "pickup", "c": "pickup", "d": "drop", "f": "drop", "b": "park", "e": "park"}
    nodes = [Node(k, float(x), float(y), Station(k.upper(), kinds[k])) for k, (x, y) in pts.items()]
    ring = "abcdefa"
    edges = [Edge(u, v) for u, v in itertools.pairwise(ring)]
    edges += [Edge("b", "e", 4.0, max_speed=0.8), Edge("e", "b", 4.0, max_speed=0.8)]
    return Floor.from_layout(Layout("loop", nodes, edges))


def aisles_floor() -> Floor:
    """Two one-way aisles (east on y = 0, west on y = 2) joined by two-way cross-aisles of
    two-step edges; no stations, so tasks and robots use every node."""
    nodes = [Node(f"{x}-{y}", float(x), float(y)) for y in (0, 1, 2) for x in range(5)]
    edges = [Edge(f"{x}-0", f"{x + 1}-0", 1.5) for x in range(4)]
    edges += [Edge(f"{x + 1}-2", f"{x}-2", 1.0) for x in range(4)]
    for x in (0, 2, 4):
        for y in (0, 1):
            edges += [Edge(f"{x}-{y}", f"{x}-{y + 1}", 2.0), Edge(f"{x}-{y + 1}", f"{x}-{y}", 2.0)]
    edges += [Edge("1-1", "1-0"), Edge("3-2", "3-1"), Edge("3-1", "3-0")]
    edges += [Edge("1-2", "1-1"), Edge("1-1", "2-1"), Edge("2-1", "1-1")]
    edges += [Edge("3-1", "4-1"), Edge("4-1", "3-1")]
    return Floor.from_layout(Layout("aisles", nodes, edges), speed=0.8)


def floor_instance(floor: Floor, seed: int, agents: int, tasks: int) -> Instance:
    """Robots on homes (some on task starts, so that pickups happen at the start), tasks
    between stations in bursts and trickles, deadlines from tight to loose."""
    rng = np.random.default_rng(seed)
    spots = np.concatenate([floor.homes, floor.starts])
    pos = rng.choice(spots, size=agents)
    ability = rng.integers(0, 3, size=agents)
    start = rng.choice(floor.starts, size=tasks)
    end = np.array([rng.choice(floor.ends[floor.ends != s]) for s in start])
    create = np.sort(np.where(rng.random(tasks) < 0.3, 0, rng.integers(0, 40, size=tasks)))
    slack = rng.integers(0, 25, size=tasks)
    return Instance(
        width=0,
        height=0,
        agent_pos=pos.reshape(-1, 1).astype(np.int64),
        agent_ability=ability.astype(np.int64),
        task_id=np.arange(tasks, dtype=np.int64),
        task_start=start.reshape(-1, 1).astype(np.int64),
        task_end=end.reshape(-1, 1).astype(np.int64),
        task_create=create.astype(np.int64),
        task_deadline=(create + floor.travel[start, end] + slack).astype(np.int64),
        task_ability=rng.integers(0, ability.max() + 1, size=tasks).astype(np.int64),
        name=floor.map_id,
        floor=floor,
    )


def on_grid_floor(inst: Instance) -> Instance:
    """A grid instance on ``grid:WxH`` built as a floor: cell ``(x, y)`` is node ``y W + x``."""
    w = inst.width

    def node(cells: np.ndarray) -> np.ndarray:
        return (cells[:, 1] * w + cells[:, 0]).reshape(-1, 1)

    return replace(
        inst,
        width=0,
        height=0,
        agent_pos=node(inst.agent_pos),
        task_start=node(inst.task_start),
        task_end=node(inst.task_end),
        floor=floor_of(f"grid:{inst.width}x{inst.height}"),
    )


@dataclass(frozen=True)
class Case:
    inst: Instance
    lookahead: int
    queue: int
    max_steps: int
    shape: env.EnvShape
    bid_style: str
    bid_seed: int = 0


def shipped(layout: str, agents: int, tasks: int, seed: int, k: int, n: int) -> Instance:
    cfg = EnvConfig(layout=layout, num_agents=agents, num_tasks=tasks, lookahead=k, queue=n)
    return generate(cfg, seed)


def grid_instance(seed: int) -> Instance:
    return on_grid_floor(generate(EnvConfig(num_agents=5, num_tasks=20, queue=2), seed))


CASES = {
    "fleetbid-warehouse-auction": Case(
        shipped("fleetbid-warehouse", 6, 24, 0, 4, 2), 4, 2, 400, SMALL, "auction"
    ),
    "fleetbid-warehouse-uniform": Case(
        shipped("fleetbid-warehouse", 5, 20, 3, 3, 1), 3, 1, 150, SMALL, "uniform", 1
    ),
    "mapd-warehouse-auction": Case(
        shipped("mapd-warehouse", 12, 30, 0, 5, 1), 5, 1, 200, LARGE, "auction"
    ),
    "mapd-warehouse-ties": Case(
        shipped("mapd-warehouse", 10, 25, 7, 2, 0), 2, 0, 120, LARGE, "ties", 2
    ),
    "grid-10x10-floor": Case(grid_instance(4), 4, 2, 300, SMALL, "uniform", 3),
    "loop": Case(floor_instance(loop_floor(), 0, 5, 20), 3, 1, 200, SMALL, "auction"),
    "loop-sparse": Case(floor_instance(loop_floor(), 1, 6, 24), 4, 2, 200, SMALL, "sparse", 4),
    "aisles": Case(floor_instance(aisles_floor(), 2, 6, 24), 4, 0, 200, SMALL, "uniform", 5),
    "aisles-lookahead-1": Case(floor_instance(aisles_floor(), 3, 4, 16), 1, 2, 200, SMALL, "ties"),
}


# --------------------------------------------------------------------------- side by side


def reference_bids(style: str, sim: ReferenceSim, rng: np.random.Generator) -> np.ndarray:
    a, k = len(sim.agents), sim.K
    if style == "uniform":
        return rng.integers(0, 11, size=(a, k))
    if style == "sparse":
        return np.where(rng.random((a, k)) < 0.2, rng.integers(1, 11, size=(a, k)), 0)
    if style == "ties":
        return rng.choice([0, 5, 5, 10], size=(a, k))
    return auction_bids(sim.view(), rng)


def padded_bids(bids: np.ndarray, shape: env.EnvShape, rng: np.random.Generator) -> jax.Array:
    """The bids in the padded shape, with junk (even out-of-range levels) in the padding."""
    out = rng.integers(-3, 16, size=(shape.num_agents, shape.lookahead))
    out[: bids.shape[0], : bids.shape[1]] = bids
    return jnp.asarray(out, dtype=jnp.int32)


def index(value: int | None) -> int:
    return -1 if value is None else value


def assert_same(sim: ReferenceSim, state: env.EnvState, case: Case) -> None:
    s = jax.device_get(state)
    a, m = sim.inst.num_agents, sim.inst.num_tasks
    where = f"{sim.inst.name} t={sim.t}"
    assert int(s.t) == sim.t, where
    assert (bool(s.terminated), bool(s.truncated)) == (sim.terminated, sim.truncated), where
    assert int(s.completed) == sim.completed, where

    agents = sim.agents
    assert np.asarray(s.agent_pos)[:a].tolist() == [list(g.pos) for g in agents], where
    assert np.asarray(s.edge_next)[:a].tolist() == [g.next for g in agents], where
    assert np.asarray(s.edge_left)[:a].tolist() == [g.left for g in agents], where
    name = sim.inst.floor.map_id if sim.inst.floor is not None else ""
    ON_EDGE[name] = max(ON_EDGE[name], max(g.left for g in agents))
    assert np.asarray(s.current)[:a].tolist() == [index(g.current) for g in agents], where
    assert np.asarray(s.loaded)[:a].tolist() == [g.loaded for g in agents], where
    queue, queue_len = np.asarray(s.queue), np.asarray(s.queue_len)
    assert [queue[j, : queue_len[j]].tolist() for j in range(a)] == [g.queue for g in agents]
    assert np.asarray(s.distance)[:a].tolist() == [g.distance for g in agents], where
    assert np.asarray(s.reward)[:a].tolist() == sim.reward.tolist(), where
    assert not np.any(np.asarray(s.reward)[a:]) and not np.any(np.asarray(s.distance)[a:])

    for field in ("assign", "pickup", "complete", "agent"):
        got = np.asarray(getattr(s, f"task_{field}"))
        assert got[:m].tolist() == [getattr(r, field) for r in sim.tasks], (where, field)
        assert np.all(got[m:] == -1), (where, field)
    agent_pos = np.asarray(s.task_agent_pos)[:m].tolist()
    assert agent_pos == [[-1] if r.agent_pos is None else list(r.agent_pos) for r in sim.tasks]

    assert np.flatnonzero(np.asarray(env.global_queue(s))).tolist() == sim.queue, where
    lookahead = np.asarray(s.lookahead)
    assert lookahead[lookahead >= 0].tolist() == sim.lookahead_set(), where

    got_view, want_view = env.to_auction_view(view_jax(state)), sim.view()
    assert got_view.floor is sim.floor
    for field in want_view.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(got_view, field), getattr(want_view, field), field)
    obs = np.asarray(observe_jax(state))[:a, : case.lookahead]
    np.testing.assert_array_equal(obs, observe(want_view), err_msg=where)
    bids = np.asarray(bid_jax(state))
    want_bids = auction_bids(want_view, np.random.default_rng(0))
    assert bids[:a, : case.lookahead].tolist() == want_bids.tolist(), where
    assert not np.any(bids[:, case.lookahead :]), where  # (padded agents' bids are masked by step)


def same_metrics(got: dict[str, float], want: dict[str, float]) -> bool:
    return got.keys() == want.keys() and all(
        (math.isnan(got[k]) and math.isnan(want[k])) or got[k] == want[k] for k in want
    )


def run_side_by_side(case: Case) -> env.EnvState:
    inst = case.inst
    assert inst.floor is not None
    LAYOUTS[case.shape].add(inst.floor.map_id)
    sim = ReferenceSim(inst, case.lookahead, case.queue, case.max_steps)
    params = env.make_params(case.shape, case.lookahead, case.queue, case.max_steps, inst.floor)
    state = reset(env.pad_instance(inst, case.shape), params)
    rng = np.random.default_rng(case.bid_seed)
    assert_same(sim, state, case)
    while not sim.done:
        bids = reference_bids(case.bid_style, sim, rng)
        want_reward = sim.step(bids)
        state, reward = step(padded_bids(bids, case.shape, rng), state)
        reward = np.asarray(reward)
        assert reward[: len(want_reward)].tolist() == want_reward.tolist(), f"t={sim.t}"
        assert not np.any(reward[len(want_reward) :])
        assert_same(sim, state, case)

    frozen, reward = step(padded_bids(np.full((1, 1), 10), case.shape, rng), state)
    assert not np.any(np.asarray(reward))
    jax.tree_util.tree_map(np.testing.assert_array_equal, jax.device_get(state), frozen)
    assert same_metrics(env.metrics(state), reference_metrics(sim))
    assert all(n == 1 for n in TRACES.values()), TRACES
    return state


@pytest.mark.parametrize("name", list(CASES))
def test_layout__matches_reference_step_by_step(name: str):
    run_side_by_side(CASES[name])


@st.composite
def random_floors(draw: st.DrawFn) -> Floor:
    """A small floor: a one-way ring through every node (so every node reaches every other)
    plus chords one-way or two-way, of lengths and speed limits that give 1 to 8 steps."""
    n = draw(st.integers(3, 9))
    xy = draw(
        st.lists(
            st.tuples(st.integers(0, 6), st.integers(0, 6)), min_size=n, max_size=n, unique=True
        )
    )
    nodes = [Node(f"n{i}", float(x), float(y)) for i, (x, y) in enumerate(xy)]
    lengths = st.sampled_from([None, 0.6, 1.0, 1.5, 2.5, 3.7])
    limits = st.sampled_from([None, None, 0.5])
    edges = [Edge(f"n{i}", f"n{(i + 1) % n}", draw(lengths), draw(limits)) for i in range(n)]
    chords = st.tuples(st.integers(0, n - 1), st.integers(0, n - 1), lengths, st.booleans())
    for u, v, length, both in draw(st.lists(chords, max_size=n)):
        if u != v:
            edges += [Edge(f"n{u}", f"n{v}", length)] + both * [Edge(f"n{v}", f"n{u}", length)]
    speed = draw(st.sampled_from([1.0, 1.0, 0.8]))
    return Floor.from_layout(Layout("random", nodes, edges), speed=speed)


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    random_floors(),
    st.integers(0, 2**16),
    st.integers(1, SMALL.lookahead),
    st.integers(0, SMALL.queue),
    st.sampled_from(["uniform", "sparse", "ties", "auction"]),
)
def test_layout__random_small_floors_match_reference(
    floor: Floor, seed: int, k: int, n: int, style: str
):
    inst = floor_instance(floor, seed, agents=1 + seed % SMALL.num_agents, tasks=1 + seed % 20)
    run_side_by_side(Case(inst, k, n, 120, SMALL, style, seed))


def test_layout__grid_floor_runs_as_the_grid_does():
    """``grid:10x10`` as a floor and the report's grid: the same episode, move for move."""
    shape = env.EnvShape(5, 20, 5, 2)
    layout_shape = replace(shape, num_nodes=100)
    run = jax.jit(lambda s, k: env.run_episode(env.auction_policy, s, k))
    for seed in range(3):
        inst = generate(EnvConfig(num_agents=5, num_tasks=20, queue=2), seed)
        on_floor = on_grid_floor(inst)
        states = []
        for i, s in ((inst, shape), (on_floor, layout_shape)):
            params = env.make_params(s, 5, 2, 300, i.floor)
            state = jax.jit(env.reset)(env.pad_instance(i, s), params)
            states.append(run(state, jax.random.key(seed)))
        grid, floor = jax.device_get(states)
        cells = np.asarray(grid.agent_pos)
        nodes = np.asarray(floor.agent_pos)[:, 0]
        assert nodes.tolist() == (cells[:, 1] * 10 + cells[:, 0]).tolist()
        for field in ("t", "distance", "reward", "task_assign", "task_pickup", "task_complete"):
            want = np.asarray(getattr(grid, field))
            assert np.asarray(getattr(floor, field)).tolist() == want.tolist(), field
        assert same_metrics(env.metrics(grid), env.metrics(floor))


def test_layout__one_trace_per_shape_across_layouts():
    """Three layouts padded to one node count, two sizes of episode: one trace of each."""
    count: collections.Counter[str] = collections.Counter()

    def counting(name: str, fn: Any) -> Any:
        def traced(*args: Any) -> Any:
            count[name] += 1
            return fn(*args)

        return jax.jit(traced)

    reset_c = counting("reset", env.reset)
    run_c = counting("run", lambda s, k: env.run_episode(env.auction_policy, s, k))
    obs_c = counting("observe", env.observe)
    shape = env.EnvShape(6, 20, 4, 1, num_nodes=300)
    instances = [
        shipped("fleetbid-warehouse", 6, 20, 1, 4, 1),
        grid_instance(1),
        floor_instance(loop_floor(), 5, 3, 11),
    ]
    for inst in instances:
        params = env.make_params(shape, 3, 1, 200, inst.floor)
        state = reset_c(env.pad_instance(inst, shape), params)
        obs_c(state)
        run_c(state, jax.random.key(0))
    assert len({inst.floor.map_id for inst in instances if inst.floor is not None}) == 3
    assert dict(count) == {"reset": 1, "run": 1, "observe": 1}


def test_layout__differential_cases_share_one_program_per_shape():
    """After the tests above (file order): several layouts per shape, each function traced once."""
    if not TRACES:
        pytest.skip("runs after the side-by-side tests")
    assert {shape for _, shape in TRACES} == {SMALL, LARGE}
    assert len(LAYOUTS[SMALL]) >= 3, LAYOUTS
    # robots were seen midway along edges of several steps (the shipped warehouse, the loop)
    assert ON_EDGE["fleetbid-warehouse"] >= 2 and ON_EDGE["loop"] >= 4, ON_EDGE
    assert all(n == 1 for n in TRACES.values()), TRACES


# --------------------------------------------------------------------------- batches and helpers


def test_layout__batches_native_and_vmap_equal_the_reference():
    cfg = EnvConfig(layout="fleetbid-warehouse", num_agents=5, num_tasks=15, lookahead=3, queue=1)
    inst, params = env.generate_batch(cfg, seed=3, episodes=4)
    assert params.shape.num_nodes == 259 and inst.agent_pos.shape == (5, 1, 4)
    key = jax.random.key(0)
    native = jax.jit(lambda s, k: env.run_episode(env.auction_policy, s, k))(
        jax.jit(env.reset)(inst, params), key
    )
    want = []
    for e in range(4):
        sim = ReferenceSim(generate(cfg, 3, e), cfg.lookahead, cfg.queue, cfg.horizon)
        sim.run(lambda v: auction_bids(v, np.random.default_rng(0)))
        want.append(reference_metrics(sim))
    got = env.batch_metrics(native)
    assert all(same_metrics(g, w) for g, w in zip(got, want, strict=True))

    # jax.vmap over a leading batch axis: the floor (no batch axis) goes in unmapped, and
    # comes out of reset broadcast to every episode, so each mapped step sees its own tables
    lead_inst, lead_params = env.to_leading(inst), env.to_leading(params)
    axes = replace(jax.tree_util.tree_map(lambda _: 0, lead_params), floor=None)
    states = jax.jit(jax.vmap(env.reset, in_axes=(0, axes)))(lead_inst, lead_params)
    run = jax.jit(jax.vmap(lambda s: env.run_episode(env.auction_policy, s, key)))
    mapped = run(states)
    assert mapped.params.floor.travel.shape == (4, 259, 259)

    def no_floor(s: env.EnvState) -> env.EnvState:
        return replace(s, params=replace(s.params, floor=None))

    got_mapped = env.to_trailing(no_floor(mapped))
    jax.tree_util.tree_map(
        np.testing.assert_array_equal, jax.device_get(no_floor(native)), jax.device_get(got_mapped)
    )
    one = env.unstack(native, 2)
    assert one.params.floor is native.params.floor and int(one.t) == int(native.t[2])


def test_layout__padding_and_params_refuse_the_wrong_world():
    inst = shipped("fleetbid-warehouse", 3, 5, 0, 2, 0)
    grid_shape = env.EnvShape(3, 5, 2, 0)
    with pytest.raises(ValueError, match="layout"):
        env.pad_instance(inst, grid_shape)
    with pytest.raises(ValueError, match="does not fit"):
        env.pad_instance(inst, replace(grid_shape, num_nodes=100))
    with pytest.raises(ValueError, match="grid"):
        env.pad_instance(generate(EnvConfig(num_agents=3, num_tasks=5), 0), SMALL)
    with pytest.raises(ValueError, match="floor"):
        env.make_params(SMALL, 2, 0, 10)
    with pytest.raises(ValueError, match="floor"):
        env.make_params(grid_shape, 2, 0, 10, inst.floor)
    with pytest.raises(ValueError, match="does not fit"):
        env.make_params(replace(grid_shape, num_nodes=100), 2, 0, 10, inst.floor)
    with pytest.raises(ValueError, match="share one layout"):
        env.stack_instances([inst, floor_instance(loop_floor(), 0, 3, 5)], SMALL)
    assert env.shape_of([inst], 2, 0) == replace(grid_shape, num_nodes=259)
