"""The JAX simulator with traffic on (SPEC §10) against the reference, step for step.

The reference's PIBT planner (:class:`fleetbid.core.traffic.Traffic`) is the specification;
:mod:`fleetbid.sim.env_traffic` must give the same moves. After every step both agree on every
robot's node, edge progress, distance and reward and on the step's rewards; at the end on the
§4 and §10 metrics (wait steps, conflicts). Layouts: ``grid:6x6`` (a grid as a floor),
``fleetbid-warehouse`` (edges of several steps, one-way aisles, dead-end spurs, staging spots)
and ``mapd-warehouse``; one batch runs episodes with fewer robots than the padded shape.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from fleetbid.core.dispatchers import auction_bids
from fleetbid.core.traffic import count_conflicts
from fleetbid.sim import env
from fleetbid.sim.generator import generate, traffic_seed
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig

pytestmark = pytest.mark.xdist_group("sim-env-traffic")  # one worker: one compile per shape

step = jax.jit(env.step)
reset = jax.jit(env.reset)
policy = jax.jit(env.auction_policy)


def run_side_by_side(cfg: EnvConfig, seed: int, agents: list[int], shape_agents: int) -> None:
    """Episodes of ``cfg`` with ``agents[e]`` robots each, padded to ``shape_agents``: the JAX
    batch and one reference per episode, compared after every step."""
    floor = cfg.floor
    assert floor is not None
    cfgs = [cfg.with_(num_agents=a) for a in agents]
    insts = [generate(c, seed, e) for e, c in enumerate(cfgs)]
    shape = env.EnvShape(
        shape_agents, cfg.num_tasks, cfg.lookahead, cfg.queue, floor.num_nodes, traffic=True
    )
    horizon = max(c.horizon for c in cfgs)
    params = env.make_params(
        shape,
        [cfg.lookahead] * len(insts),
        [cfg.queue] * len(insts),
        [horizon] * len(insts),
        floor,
        traffic_seeds=[traffic_seed(seed, e) for e in range(len(insts))],
        num_agents=agents,
        staging=min(agents) // 2,
    )
    state = reset(env.stack_instances(insts, shape), params)
    sims = [
        ReferenceSim(
            inst,
            cfg.lookahead,
            cfg.queue,
            horizon,
            traffic=True,
            traffic_seed=traffic_seed(seed, e),
            staging=min(agents) // 2,
        )
        for e, inst in enumerate(insts)
    ]
    rng = np.random.default_rng(0)
    key = jax.random.key(0)
    moved_on_edge = 0
    for t in range(horizon):
        bids = policy(key, env.view(state))
        host_bids = np.asarray(bids)
        rewards = []
        for e, sim in enumerate(sims):
            a = agents[e]
            if sim.done:
                rewards.append(np.zeros(a))
                continue
            ref_bids = auction_bids(sim.view(), rng)
            assert (host_bids[:a, : cfg.lookahead, e] == ref_bids).all(), (t, e)
            rewards.append(sim.step(ref_bids))
        state, reward = step(state, bids)
        pos = np.asarray(state.agent_pos)[:, 0, :]
        nxt = np.asarray(state.edge_next)
        left = np.asarray(state.edge_left)
        dist = np.asarray(state.distance)
        rew = np.asarray(reward)
        for e, sim in enumerate(sims):
            a = agents[e]
            where = f"step {t}, episode {e}"
            assert pos[:a, e].tolist() == [r.pos[0] for r in sim.agents], where
            assert nxt[:a, e].tolist() == [r.next for r in sim.agents], where
            assert left[:a, e].tolist() == [r.left for r in sim.agents], where
            assert dist[:a, e].tolist() == [r.distance for r in sim.agents], where
            assert np.allclose(rew[:a, e], rewards[e]), where
            moved_on_edge += int((nxt[:a, e] >= 0).sum())
        if all(sim.done for sim in sims):
            break
    assert all(sim.terminated for sim in sims), "every episode completes"
    for e, (sim, got) in enumerate(zip(sims, env.batch_metrics(state), strict=True)):
        want = reference_metrics(sim)
        assert want["conflicts"] == 0.0 and got["conflicts"] == 0.0
        assert count_conflicts(floor, np.asarray(sim.positions)).total == 0
        for name, value in want.items():
            same = (math.isnan(value) and math.isnan(got[name])) or value == pytest.approx(
                got[name]
            )
            assert same, (e, name, value, got[name])
    if floor.layout.map_id == "fleetbid-warehouse":
        assert moved_on_edge > 0, "robots were seen on edges of several steps"


def test_grid_as_floor_with_padding() -> None:
    cfg = EnvConfig(layout="grid:6x6", num_agents=6, num_tasks=24, lookahead=4, traffic=True)
    run_side_by_side(cfg, seed=3, agents=[6, 4], shape_agents=7)


def test_fleetbid_warehouse() -> None:
    cfg = EnvConfig(
        layout="fleetbid-warehouse", num_agents=24, num_tasks=60, lookahead=5, traffic=True
    )
    run_side_by_side(cfg, seed=1, agents=[24, 24], shape_agents=24)


def test_mapd_warehouse() -> None:
    cfg = EnvConfig(layout="mapd-warehouse", num_agents=40, num_tasks=80, lookahead=5, traffic=True)
    run_side_by_side(cfg, seed=2, agents=[40, 40], shape_agents=40)


def test_traffic_needs_a_layout_shape() -> None:
    with pytest.raises(ValueError, match="traffic needs a layout"):
        env.EnvShape(4, 8, 2, 0, num_nodes=0, traffic=True)


def test_traffic_shape_needs_its_tables() -> None:
    cfg = EnvConfig(layout="grid:4x4", num_agents=3, num_tasks=5, traffic=True)
    inst, params = env.generate_batch(cfg, seed=0, episodes=2)
    bare = env.EnvParams(
        lookahead=params.lookahead,
        queue=params.queue,
        max_steps=params.max_steps,
        shape=params.shape,
        floor=params.floor,
    )
    with pytest.raises(ValueError, match="road graph"):
        env.reset(inst, bare)
