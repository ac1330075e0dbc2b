"""SPEC §4 metrics on a hand-computed episode, and their aggregation over episodes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from fleetbid.sim.metrics import METRICS, episode_metrics, means, reference_metrics, summarize

# 2 agents, 3 tasks on a 5 x 5 grid, K = 2, N = 0.
#
#   A0 (0, 0) ability 0   T0: (1, 0) -> (3, 0), create 0, deadline 3, ability 0
#   A1 (4, 4) ability 1   T1: (4, 4) -> (4, 2), create 0, deadline 10, ability 1
#                         T2: (2, 2) -> (2, 4), create 1, deadline 5, ability 0
#
# t  bids (A0 | A1)     what happens                                           rewards
# 0  [10,0] | [0,10]    T0 -> A0, T1 -> A1 (assign 0). A1 stands on T1's start: [-1, -1]
#                       pickup 0, moves to (4, 3). A0 moves to (1, 0): pickup 1.
# 1  [10,0] | [0,0]     both hold a task: no award. A0 (2, 0). A1 (4, 2):       [-1+50, -1+100+50]
#                       T1 complete 2 (deadline 10: on time).
# 2  [10,0] | [10,0]    A0 still holds T0: only A1 bids, T2 -> A1 (assign 2).   [-1+100+50, -1+50]
#                       A0 (3, 0): T0 complete 3 = deadline: not late. A1 (3, 2).
# 3  -                  A1 (2, 2): pickup 4.                                    [0, -1]
# 4  -                  A1 (2, 3).                                              [0, -1]
# 5  -                  A1 (2, 4): T2 complete 6 > deadline 5: late.            [50, -1+100-60+50]
SCRIPT = [
    [[10, 0], [0, 10]],
    [[10, 0], [0, 0]],
    [[10, 0], [10, 0]],
    [[0, 0], [0, 0]],
    [[0, 0], [0, 0]],
    [[0, 0], [0, 0]],
]
STEP_REWARDS = [[-1, -1], [49, 149], [149, 49], [0, -1], [0, -1], [50, 89]]

EXPECTED = {
    "reward": 531.0,  # -9 moves + 3 * 100 - 60 + 3 * 50 * 2 agents
    "delay_mean": -7 / 3,  # complete - deadline: 3 - 3, 2 - 10, 6 - 5
    "delay_sum": -7.0,
    "lateness_mean": 1 / 3,
    "late_rate": 1 / 3,
    "leadtime_mean": 10 / 3,  # complete - create: 3, 2, 5
    "leadtime_sum": 10.0,
    "wait_mean": 1 / 3,  # assign - create: 0, 0, 1
    "norm_distance": 1.5,  # 9 cells moved / (2 + 2 + 2)
    "makespan": 6.0,
    "completed": 3.0,
    "steps": 6.0,
    "truncated": 0.0,
    "throughput": 500.0,  # §10: 3 completed per 6 steps, per 1000 steps
    "service_time": 10 / 3,  # §10: the MAPD name of leadtime_mean
}


@pytest.fixture
def episode(scenario, make_sim):
    inst = scenario(
        [((0, 0), 0), ((4, 4), 1)],
        [
            {"start": (1, 0), "end": (3, 0), "create": 0, "deadline": 3, "ability": 0},
            {"start": (4, 4), "end": (4, 2), "create": 0, "deadline": 10, "ability": 1},
            {"start": (2, 2), "end": (2, 4), "create": 1, "deadline": 5, "ability": 0},
        ],
        grid=(5, 5),
    )
    sim = make_sim(inst, lookahead=2, queue=0, max_steps=100)
    rewards = [sim.step(np.asarray(bids)).tolist() for bids in SCRIPT]
    return sim, rewards


def test_metrics__names_are_the_spec_table():
    assert tuple(EXPECTED) == METRICS


def test_hand_episode__scripted_trajectory(episode):
    sim, rewards = episode
    assert rewards == STEP_REWARDS
    assert sim.terminated and not sim.truncated
    assert [(t.assign, t.pickup, t.complete, t.agent) for t in sim.tasks] == [
        (0, 1, 3, 0),
        (0, 0, 2, 1),
        (2, 4, 6, 1),
    ]
    assert [a.distance for a in sim.agents] == [3, 6]
    assert sim.reward.tolist() == [247.0, 284.0]


def test_reference_metrics__every_value_of_the_hand_episode(episode):
    sim, _ = episode
    metrics = reference_metrics(sim)
    assert set(metrics) == set(METRICS)
    assert metrics == pytest.approx(EXPECTED)


def test_episode_metrics__counts_only_completed_tasks():
    metrics = episode_metrics(
        reward=-12.0,
        distance=12,
        start=[(0, 0), (0, 0), (5, 5)],
        end=[(0, 4), (3, 0), (5, 6)],
        create=[0, 2, 4],
        deadline=[10, 4, 9],
        assign=[1, 3, -1],
        complete=[8, 9, -1],
        steps=20,
        truncated=True,
    )
    assert metrics == pytest.approx(
        {
            "reward": -12.0,
            "delay_mean": 1.5,  # (8 - 10 + 9 - 4) / 2
            "delay_sum": 3.0,
            "lateness_mean": 2.5,
            "late_rate": 0.5,
            "leadtime_mean": 7.5,  # (8 + 7) / 2
            "leadtime_sum": 15.0,
            "wait_mean": 1.0,
            "norm_distance": 12 / 7,
            "makespan": 9.0,
            "completed": 2.0,
            "steps": 20.0,
            "truncated": 1.0,
            "throughput": 100.0,  # 2 completed in 20 steps
            "service_time": 7.5,
        }
    )


def test_episode_metrics__nothing_completed_gives_nan_means():
    metrics = episode_metrics(
        reward=-3.0,
        distance=3,
        start=[(0, 0)],
        end=[(1, 0)],
        create=[0],
        deadline=[5],
        assign=[0],
        complete=[-1],
        steps=3,
        truncated=True,
    )
    for name in ("delay_mean", "lateness_mean", "late_rate", "leadtime_mean", "wait_mean"):
        assert math.isnan(metrics[name])
    assert math.isnan(metrics["norm_distance"]) and math.isnan(metrics["makespan"])
    assert (metrics["delay_sum"], metrics["leadtime_sum"], metrics["completed"]) == (0.0, 0.0, 0.0)
    assert (metrics["steps"], metrics["truncated"], metrics["reward"]) == (3.0, 1.0, -3.0)


def test_summarize__mean_and_student_t_95_interval():
    values = [1.0, 2.0, 3.0, 4.0]
    per_episode = [dict.fromkeys(METRICS, v) for v in values]
    summary = summarize(per_episode)
    assert set(summary) == set(METRICS)
    # By hand: mean 2.5, s = sqrt(5/3), t_{0.975, 3} = 3.182446305284263.
    half = 3.182446305284263 * math.sqrt(5 / 3) / math.sqrt(4)
    for name in METRICS:
        assert summary[name]["mean"] == 2.5
        assert summary[name]["n"] == 4
        assert summary[name]["ci95"] == pytest.approx(half, rel=1e-12)
    low, high = stats.t.interval(0.95, 3, loc=2.5, scale=stats.sem(values))
    assert summary["reward"]["ci95"] == pytest.approx(high - 2.5, rel=1e-12)
    assert summary["reward"]["ci95"] == pytest.approx(2.5 - low, rel=1e-12)


def test_summarize__leaves_out_nan_episodes_and_handles_small_n():
    per_episode = [
        {**dict.fromkeys(METRICS, 1.0), "delay_mean": math.nan},
        {**dict.fromkeys(METRICS, 3.0), "delay_mean": 6.0},
    ]
    summary = summarize(per_episode)
    assert summary["reward"]["mean"] == 2.0
    assert summary["reward"]["ci95"] == pytest.approx(stats.t.ppf(0.975, 1) * 1.0)
    assert (summary["delay_mean"]["mean"], summary["delay_mean"]["n"]) == (6.0, 1)
    assert math.isnan(summary["delay_mean"]["ci95"])  # one value: no interval
    empty = summarize([dict.fromkeys(METRICS, math.nan)])
    assert math.isnan(empty["reward"]["mean"]) and empty["reward"]["n"] == 0


def test_means__is_the_mean_of_each_metric(episode):
    sim, _ = episode
    first = reference_metrics(sim)
    second = {**first, "reward": first["reward"] + 10.0}
    assert means([first, second]) == pytest.approx({**EXPECTED, "reward": 536.0})
