"""The JAX simulator against the reference, step by step (the JaxMARL correspondence test).

Hypothesis draws scenarios (generator configs and hand-built task lists with their own
creation times and ids), sizes A, M, K, N, grids, horizons and bid streams. Each example runs
the reference and the JAX env side by side and compares, after every step, everything the
reference exposes: clock, flags, agents (cell, current task, loaded, individual queue,
distance, reward), tasks (assign, pickup, complete, winner, winner's cell), the global queue
and look-ahead set, the auction view and the observation; then the final §4 metrics. The
examples are padded to two shapes, and each jitted function must trace once per shape.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetbid.core.dispatchers import auction_bids
from fleetbid.core.observation import observe
from fleetbid.sim import env
from fleetbid.sim.generator import generate, instance_from_scenario
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance

# the last test reads what the side-by-side tests recorded: one worker, in file order
pytestmark = pytest.mark.xdist_group("sim-env-differential")

SHAPES = (env.EnvShape(4, 10, 4, 2), env.EnvShape(7, 30, 8, 4))
MAX_STEPS = 150  # caps the horizon so that an example stays short
TRACES: collections.Counter[tuple[str, env.EnvShape]] = collections.Counter()


def counted(name: str, fn: Any) -> Any:
    """``jax.jit(fn)`` counting its traces per shape (a Python side effect of tracing)."""

    def traced(*args: Any) -> Any:
        params = args[1] if name == "reset" else args[0].params
        TRACES[name, params.shape] += 1
        return fn(*args)

    return jax.jit(traced)


reset = counted("reset", env.reset)
step = counted("step", env.step)
observe_jax = counted("observe", env.observe)
view_jax = counted("view", env.view)


@dataclass(frozen=True)
class Example:
    inst: Instance
    lookahead: int
    queue: int
    max_steps: int
    shape: env.EnvShape
    bid_style: str
    bid_seed: int


cells = st.tuples(st.integers(0, 20), st.integers(0, 20))


def sizes(draw: st.DrawFn, shape: env.EnvShape) -> tuple[int, int]:
    """A and M, mostly in the upper half of the shape (Hypothesis favours tiny values)."""

    def size(top: int, low: int = 1) -> int:
        big = draw(st.sampled_from([False, True, True]))
        return draw(st.integers(max(low, top // 2) if big else low, top))

    return size(shape.num_agents), size(shape.num_tasks)


@st.composite
def generated(draw: st.DrawFn, shape: env.EnvShape, width: int, height: int) -> Instance:
    a, m = sizes(draw, shape)
    abilities = draw(
        st.one_of(
            st.none(),
            st.just("random"),
            st.lists(st.integers(0, 2), min_size=a, max_size=a).map(tuple),
        )
    )
    slack_min = draw(st.integers(0, 12))
    cfg = EnvConfig(
        width=width,
        height=height,
        num_agents=a,
        num_tasks=m,
        abilities=abilities,
        initial_tasks=draw(st.one_of(st.none(), st.integers(0, m))),
        load=draw(st.sampled_from([0.3, 0.8, 1.5, 4.0])),
        slack_min=slack_min,
        slack_max=slack_min + draw(st.integers(0, 15)),
    )
    return generate(cfg, seed=draw(st.integers(0, 2**16)), episode=draw(st.integers(0, 5)))


@st.composite
def hand_built(draw: st.DrawFn, shape: env.EnvShape, width: int, height: int) -> Instance:
    a, m = sizes(draw, shape)

    def cell() -> list[int]:
        x, y = draw(cells)
        return [x % width, y % height]

    agents = [{"pos": cell(), "ability": draw(st.integers(0, 2))} for _ in range(a)]
    top = max(agent["ability"] for agent in agents)
    pattern = draw(st.sampled_from(["zero", "burst", "sparse", "mixed"]))
    if pattern == "zero":
        creates = [0] * m
    elif pattern == "burst":
        creates = [draw(st.sampled_from([0, 0, 3, 3, 3, 20])) for _ in range(m)]
    elif pattern == "sparse":
        creates = sorted(draw(st.integers(0, 80)) for _ in range(m))
    else:
        creates = [draw(st.integers(0, 40)) for _ in range(m)]
    ids = draw(st.lists(st.integers(0, 999), min_size=m, max_size=m, unique=True))
    tasks = []
    for i in range(m):
        start = cell()
        end = cell()
        while end == start:
            end = [(end[0] + 1) % width, end[1]] if width > 1 else [end[0], (end[1] + 1) % height]
        d = abs(start[0] - end[0]) + abs(start[1] - end[1])
        tasks.append(
            {
                "id": ids[i],
                "start": start,
                "end": end,
                "create": creates[i],
                "deadline": creates[i] + draw(st.integers(0, d + 25)),
                "ability": draw(st.integers(0, top)),
            }
        )
    data = {"grid": [width, height], "agents": agents, "tasks": tasks}
    return instance_from_scenario(data, name="hand-built")


@st.composite
def examples(draw: st.DrawFn) -> Example:
    shape = draw(st.sampled_from(SHAPES))
    width, height = draw(st.integers(1, 10)), draw(st.integers(1, 10))
    if width * height < 2:
        width = 2
    inst = draw(st.one_of(generated(shape, width, height), hand_built(shape, width, height)))
    lookahead = draw(st.one_of(st.integers(1, shape.lookahead), st.just(shape.lookahead)))
    queue = draw(st.one_of(st.integers(0, shape.queue), st.just(shape.queue)))
    horizon = EnvConfig(
        width=width, height=height, num_agents=inst.num_agents, num_tasks=inst.num_tasks
    ).horizon
    max_steps = draw(st.one_of(st.just(min(horizon, MAX_STEPS)), st.integers(1, 40)))
    return Example(
        inst=inst,
        lookahead=lookahead,
        queue=queue,
        max_steps=max_steps,
        shape=shape,
        bid_style=draw(st.sampled_from(["uniform", "sparse", "ties", "auction", "flat"])),
        bid_seed=draw(st.integers(0, 2**16)),
    )


def reference_bids(style: str, sim: ReferenceSim, rng: np.random.Generator) -> np.ndarray:
    a, k = len(sim.agents), sim.K
    if style == "uniform":
        return rng.integers(0, 11, size=(a, k))
    if style == "sparse":
        return np.where(rng.random((a, k)) < 0.2, rng.integers(1, 11, size=(a, k)), 0)
    if style == "ties":
        return rng.choice([0, 5, 5, 10], size=(a, k))
    if style == "auction":
        return auction_bids(sim.view(), rng)
    return np.full((a, k), 10)


def padded_bids(bids: np.ndarray, shape: env.EnvShape, rng: np.random.Generator) -> jax.Array:
    """The bids in the padded shape, with junk (even out-of-range levels) in the padding."""
    out = rng.integers(-3, 16, size=(shape.num_agents, shape.lookahead))
    out[: bids.shape[0], : bids.shape[1]] = bids
    return jnp.asarray(out, dtype=jnp.int32)


def index(value: int | None) -> int:
    return -1 if value is None else value


def assert_same(sim: ReferenceSim, state: env.EnvState, ex: Example) -> None:
    s = jax.device_get(state)
    a, m = sim.inst.num_agents, sim.inst.num_tasks
    where = f"t={sim.t}"
    assert int(s.t) == sim.t, where
    assert (bool(s.terminated), bool(s.truncated)) == (sim.terminated, sim.truncated), where
    assert int(s.completed) == sim.completed, where

    agents = sim.agents
    assert np.asarray(s.agent_pos)[:a].tolist() == [list(g.pos) for g in agents], where
    assert np.asarray(s.current)[:a].tolist() == [index(g.current) for g in agents], where
    assert np.asarray(s.loaded)[:a].tolist() == [g.loaded for g in agents], where
    queue, queue_len = np.asarray(s.queue), np.asarray(s.queue_len)
    assert [queue[j, : queue_len[j]].tolist() for j in range(a)] == [g.queue for g in agents]
    assert np.asarray(s.distance)[:a].tolist() == [g.distance for g in agents], where
    assert np.asarray(s.reward)[:a].tolist() == sim.reward.tolist(), where
    pad = slice(a, None)
    assert not np.any(np.asarray(s.reward)[pad]) and not np.any(np.asarray(s.distance)[pad])

    tasks = sim.tasks
    for field in ("assign", "pickup", "complete", "agent"):
        got = np.asarray(getattr(s, f"task_{field}"))
        assert got[:m].tolist() == [getattr(r, field) for r in tasks], (where, field)
        assert np.all(got[m:] == -1), (where, field)
    agent_pos = np.asarray(s.task_agent_pos)[:m].tolist()
    assert agent_pos == [[-1, -1] if r.agent_pos is None else list(r.agent_pos) for r in tasks]

    assert np.flatnonzero(np.asarray(env.global_queue(s))).tolist() == sim.queue, where
    lookahead = np.asarray(s.lookahead)
    assert lookahead[lookahead >= 0].tolist() == sim.lookahead_set(), where
    assert np.all(lookahead[ex.lookahead :] == -1), where

    got_view, want_view = env.to_auction_view(view_jax(state)), sim.view()
    for field in want_view.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(got_view, field), getattr(want_view, field), field)
    obs = np.asarray(observe_jax(state))[:a, : ex.lookahead]
    np.testing.assert_array_equal(obs, observe(want_view), err_msg=where)


def same_metrics(got: dict[str, float], want: dict[str, float]) -> bool:
    return got.keys() == want.keys() and all(
        (math.isnan(got[k]) and math.isnan(want[k])) or got[k] == want[k] for k in want
    )


def run_side_by_side(ex: Example) -> None:
    sim = ReferenceSim(ex.inst, ex.lookahead, ex.queue, ex.max_steps)
    params = env.make_params(ex.shape, ex.lookahead, ex.queue, ex.max_steps)
    state = reset(env.pad_instance(ex.inst, ex.shape), params)
    rng = np.random.default_rng(ex.bid_seed)
    assert_same(sim, state, ex)
    while not sim.done:
        bids = reference_bids(ex.bid_style, sim, rng)
        want_reward = sim.step(bids)
        state, reward = step(state, padded_bids(bids, ex.shape, rng))
        reward = np.asarray(reward)
        assert reward[: len(want_reward)].tolist() == want_reward.tolist(), f"t={sim.t}"
        assert not np.any(reward[len(want_reward) :])
        assert_same(sim, state, ex)

    frozen, reward = step(state, padded_bids(np.full((1, 1), 10), ex.shape, rng))
    assert not np.any(np.asarray(reward))
    jax.tree_util.tree_map(np.testing.assert_array_equal, jax.device_get(state), frozen)
    assert same_metrics(env.metrics(state), reference_metrics(sim))
    assert all(n == 1 for n in TRACES.values()), TRACES


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(examples())
def test_env__matches_reference_step_by_step(ex: Example):
    run_side_by_side(ex)


def test_env__differential_examples_traced_once_per_shape():
    """After the Hypothesis test (file order): both shapes used, each function traced once."""
    if not TRACES:
        pytest.skip("runs after test_env__matches_reference_step_by_step")
    assert {shape for _, shape in TRACES} == set(SHAPES)
    assert all(n == 1 for n in TRACES.values()), TRACES


REPORT_SIZED = [
    (EnvConfig(), "uniform"),  # 4A20T_K5_N0
    (EnvConfig(lookahead=1), "auction"),  # 4A20T_K1_N0
    (EnvConfig(num_agents=10, lookahead=20, queue=4), "uniform"),  # 10A20T_K20_N4
    (EnvConfig(num_agents=20, num_tasks=80, lookahead=10, queue=2), "auction"),
    (EnvConfig(num_agents=3, num_tasks=40, queue=1, abilities="random"), "ties"),
]


@pytest.mark.parametrize(
    ("cfg", "style"), REPORT_SIZED, ids=[f"{c.run_name}-{s}" for c, s in REPORT_SIZED]
)
def test_env__matches_reference_on_report_sized_episodes(cfg: EnvConfig, style: str):
    shape = env.EnvShape(cfg.num_agents, cfg.num_tasks, cfg.lookahead, cfg.queue)
    inst = generate(cfg, seed=2024)
    run_side_by_side(Example(inst, cfg.lookahead, cfg.queue, cfg.horizon, shape, style, 7))
