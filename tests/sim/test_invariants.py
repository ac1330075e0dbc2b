"""Invariants of the reference simulator (SPEC §2–§4) over random configs, seeds and bidders."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from fleetbid.core.dispatchers import DISPATCHERS, get_dispatcher
from fleetbid.sim.generator import generate
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import (
    COMPLETE_REWARD,
    LATE_PENALTY,
    TEAM_REWARD,
    UNSET,
    ReferenceSim,
)
from fleetbid.sim.types import EnvConfig

BIDDERS = (*sorted(DISPATCHERS), "sparse")


def make_bidder(name, rng):
    if name == "sparse":  # random levels on few pairs, so tasks wait and queues stay long
        return lambda view: np.where(
            rng.random((view.num_agents, view.num_slots)) < 0.2,
            rng.integers(0, 11, (view.num_agents, view.num_slots)),
            0,
        )
    dispatcher = get_dispatcher(name)
    return lambda view: dispatcher(view, rng)


@st.composite
def episodes(draw):
    width = draw(st.integers(2, 6))
    height = draw(st.integers(1, 5))
    agents = draw(st.integers(1, 4))
    cfg = EnvConfig(
        width=width,
        height=height,
        num_agents=agents,
        num_tasks=draw(st.integers(1, 10)),
        lookahead=draw(st.integers(1, 4)),
        queue=draw(st.integers(0, 2)),
        abilities=draw(st.sampled_from([None, "random"])),
        load=draw(st.floats(0.3, 3.0)),
    )
    seed = draw(st.integers(0, 2**16))
    inst = generate(cfg, seed, episode=draw(st.integers(0, 3)))
    max_steps = draw(st.one_of(st.just(cfg.horizon), st.integers(1, 30)))
    bidder = draw(st.sampled_from(BIDDERS))
    return cfg, inst, max_steps, bidder, seed


def check_state(sim: ReferenceSim) -> None:
    """Holdings, queue and bookkeeping after a step."""
    cap = sim.N + 1
    holder: dict[int, int] = {}
    for j, agent in enumerate(sim.agents):
        held = ([agent.current] if agent.current is not None else []) + agent.queue
        assert len(held) == agent.held() <= cap
        for i in held:
            assert i not in holder, f"task {i} held by agents {holder[i]} and {j}"
            holder[i] = j
    queued = set(sim.queue)
    assert len(queued) == len(sim.queue)
    assert not queued & set(holder)
    for task in sim.tasks:
        i = task.index
        if task.create > sim.t:  # arrivals of step t are done at the end of step t - 1
            assert i not in queued and i not in holder and task.assign == UNSET
        elif task.complete != UNSET:
            assert i not in queued and i not in holder
        elif task.assign != UNSET:
            assert holder.get(i) == task.agent
        else:
            assert i in queued
        if task.agent != UNSET:
            assert sim.agents[task.agent].ability >= task.ability
    assert sim.completed == sum(t.complete != UNSET for t in sim.tasks)


def run_checked(cfg, inst, max_steps, bidder_name, seed):
    """One episode with every invariant checked after every step; returns the sim."""
    sim = ReferenceSim(inst, cfg.lookahead, cfg.queue, max_steps)
    bidder = make_bidder(bidder_name, np.random.default_rng(seed))
    completed_at: dict[int, int] = {}
    total = 0.0
    check_state(sim)
    while not sim.done:
        distance_before = sim.distance
        reward = sim.step(bidder(sim.view()))
        check_state(sim)
        new = [t for t in sim.tasks if t.complete != UNSET and t.index not in completed_at]
        for t in sim.tasks:
            if t.index in completed_at:
                assert t.complete == completed_at[t.index]  # completed at most once
        for t in new:
            assert t.complete == sim.t
            completed_at[t.index] = t.complete
        moves = sim.distance - distance_before
        late = sum(t.complete > t.deadline for t in new)
        expected = -moves + len(new) * (COMPLETE_REWARD + TEAM_REWARD * len(sim.agents))
        assert float(reward.sum()) == expected + late * LATE_PENALTY
        total += float(reward.sum())
    assert sim.t <= max_steps
    assert sim.truncated == (sim.t == max_steps and sim.completed < inst.num_tasks)
    if not sim.truncated:
        assert sim.completed == inst.num_tasks

    for t in sim.tasks:
        if t.assign != UNSET:
            assert t.assign >= t.create
        if t.pickup != UNSET:
            assert t.assign <= t.pickup
        if t.complete != UNSET:
            assert t.pickup <= t.complete
            d = abs(t.start[0] - t.end[0]) + abs(t.start[1] - t.end[1])
            assert t.complete - t.pickup == d  # the loaded leg is driven straight
            assert t.complete - t.create >= d  # leadtime
        else:
            assert t.pickup == UNSET or t.assign != UNSET

    metrics = reference_metrics(sim)
    assert metrics["reward"] == total == float(sim.reward.sum())
    assert metrics["completed"] == sim.completed
    assert metrics["truncated"] == float(sim.truncated)
    assert metrics["steps"] == sim.t
    if sim.completed:
        assert metrics["norm_distance"] >= 1.0
        assert metrics["late_rate"] <= 1.0
        assert metrics["makespan"] <= sim.t
    return sim


@settings(max_examples=200, deadline=None)
@given(episode=episodes())
def test_reference__invariants_hold_for_any_bidder(episode):
    sim = run_checked(*episode)
    event(f"{episode[3]}: {'truncated' if sim.truncated else 'terminated'}")


@pytest.mark.parametrize("bidder", BIDDERS)
@pytest.mark.parametrize("queue", [0, 2])
def test_reference__invariants_hold_on_report_sized_episodes(bidder, queue):
    cfg = EnvConfig(num_agents=4, num_tasks=20, lookahead=5, queue=queue)
    for seed in range(2):
        sim = run_checked(cfg, generate(cfg, seed), cfg.horizon, bidder, seed)
        if bidder not in ("random", "sparse"):
            assert sim.terminated  # the classical rules finish 4A20T well within max_steps
