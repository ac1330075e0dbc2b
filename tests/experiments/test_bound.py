"""Tests of the offline reference (SPEC §5): the solver's schedule and the lower bound."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetbid.core.dispatchers import DISPATCHERS
from fleetbid.core.types import AuctionView, IntArray
from fleetbid.experiments.bound import (
    OfflineResult,
    bound_summary,
    evaluate_routes,
    greedy_routes,
    lower_bound,
    solve_offline,
)
from fleetbid.sim.generator import generate
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import EnvConfig, Instance

Cell = tuple[int, int]
FAST = 0.3  # seconds of search for instances of a few tasks

SMALL = settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def make_instance(
    agents: list[tuple[Cell, int]],
    tasks: list[tuple[Cell, Cell, int, int, int]],
    width: int = 10,
    height: int = 10,
) -> Instance:
    """``agents``: (cell, ability); ``tasks``: (start, end, create, deadline, ability)."""
    return Instance(
        width=width,
        height=height,
        agent_pos=np.asarray([p for p, _ in agents], dtype=np.int64).reshape(-1, 2),
        agent_ability=np.asarray([a for _, a in agents], dtype=np.int64),
        task_id=np.arange(len(tasks), dtype=np.int64),
        task_start=np.asarray([t[0] for t in tasks], dtype=np.int64).reshape(-1, 2),
        task_end=np.asarray([t[1] for t in tasks], dtype=np.int64).reshape(-1, 2),
        task_create=np.asarray([t[2] for t in tasks], dtype=np.int64),
        task_deadline=np.asarray([t[3] for t in tasks], dtype=np.int64),
        task_ability=np.asarray([t[4] for t in tasks], dtype=np.int64),
        name="hand",
    )


def d(p: np.ndarray, q: np.ndarray) -> int:
    return int(np.abs(p - q).sum())


@pytest.fixture
def out_of_order() -> Instance:
    """One agent at (0, 0); serving task 1 before task 0 saves 16 cells.

    Task 0: (9, 0) → (9, 1). Task 1: (1, 0) → (8, 0). Order 1, 0 travels 1 + 7 + 1 + 1 = 10;
    order 0, 1 travels 9 + 1 + 9 + 7 = 26.
    """
    return make_instance(
        [((0, 0), 0)],
        [((9, 0), (9, 1), 0, 100, 0), ((1, 0), (8, 0), 0, 100, 0)],
    )


def generated(draw_cfg: tuple[int, int, int, int, int, int]) -> Instance:
    width, height, agents, tasks, slack_max, seed = draw_cfg
    cfg = EnvConfig(
        width=width,
        height=height,
        num_agents=agents,
        num_tasks=tasks,
        slack_min=0,
        slack_max=slack_max,
    )
    return generate(cfg, seed, 0)


small_configs = st.tuples(
    st.integers(2, 6),  # width
    st.integers(2, 6),  # height
    st.integers(1, 3),  # agents
    st.integers(1, 6),  # tasks
    st.integers(0, 20),  # slack_max: tight deadlines make lateness matter
    st.integers(0, 10_000),  # seed
)


def run_online(
    inst: Instance, dispatcher: str, lookahead: int, queue: int, max_steps: int, seed: int = 0
) -> ReferenceSim:
    """One online episode of ``dispatcher`` through the reference simulator."""
    sim = ReferenceSim(inst, lookahead, queue, max_steps)
    rng = np.random.default_rng(seed)
    bid = DISPATCHERS[dispatcher]

    def bidder(view: AuctionView) -> IntArray:
        return bid(view, rng)

    sim.run(bidder)
    return sim


def assert_feasible(inst: Instance, res: OfflineResult) -> None:
    """The schedule serves each task once, by a capable agent, with consistent times."""
    served = sorted(i for route in res.routes for i in route)
    assert served == list(range(inst.num_tasks))
    travel = 0
    for j, route in enumerate(res.routes):
        pos, t = inst.agent_pos[j], 0
        for i in route:
            assert res.agent[i] == j
            assert inst.agent_ability[j] >= inst.task_ability[i]
            assert res.pickup[i] >= inst.task_create[i]
            assert res.pickup[i] >= t + d(pos, inst.task_start[i])
            assert res.complete[i] == res.pickup[i] + d(inst.task_start[i], inst.task_end[i])
            travel += d(pos, inst.task_start[i]) + d(inst.task_start[i], inst.task_end[i])
            pos, t = inst.task_end[i], int(res.complete[i])
    assert res.travel == travel
    lateness = int(np.maximum(res.complete - inst.task_deadline, 0).sum())
    assert res.lateness_sum == lateness
    assert res.objective == pytest.approx(travel + res.lateness_weight * lateness)
    if res.source == "solver":
        assert res.solver_objective == pytest.approx(res.objective)
    # never worse than the greedy schedule it falls back to
    greedy = evaluate_routes(inst, greedy_routes(inst, res.lateness_weight), res.lateness_weight)
    assert res.objective <= greedy.objective


# --------------------------------------------------------------------------- evaluate_routes


def test_evaluate_routes__earliest_times_travel_and_metrics() -> None:
    inst = make_instance(
        [((0, 0), 0)],
        [((2, 0), (2, 3), 0, 4, 0), ((2, 3), (5, 3), 1, 100, 0)],
    )
    res = evaluate_routes(inst, [[0, 1]])
    assert res.pickup.tolist() == [2, 5]
    assert res.complete.tolist() == [5, 8]
    assert res.agent.tolist() == [0, 0]
    assert res.travel == 8
    assert res.lateness_sum == 1  # task 0: complete 5, deadline 4
    assert res.objective == 9.0
    m = res.metrics
    # -8 moves, 2 x (100 + 1 agent x 50) completions, one late: -60
    assert m["reward"] == -8 + 2 * 150 - 60
    assert m["norm_distance"] == 8 / 6
    assert m["makespan"] == 8
    assert m["steps"] == 8
    assert m["late_rate"] == 0.5
    assert m["wait_mean"] == 0.0  # assign = create offline
    assert m["leadtime_sum"] == 5 + 7
    assert m["completed"] == 2
    assert m["truncated"] == 0


def test_evaluate_routes__rejects_missing_repeated_and_incapable() -> None:
    inst = make_instance(
        [((0, 0), 0), ((1, 1), 2)],
        [((2, 0), (2, 3), 0, 9, 0), ((3, 3), (5, 3), 0, 9, 2)],
    )
    with pytest.raises(ValueError, match="not served"):
        evaluate_routes(inst, [[0], []])
    with pytest.raises(ValueError, match="already served"):
        evaluate_routes(inst, [[0], [0, 1]])
    with pytest.raises(ValueError, match="cannot serve"):
        evaluate_routes(inst, [[0, 1], []])
    with pytest.raises(ValueError, match="one route per agent"):
        evaluate_routes(inst, [[0, 1]])


def test_greedy_routes__queue_order_to_cheapest_capable_agent() -> None:
    inst = make_instance(
        [((0, 0), 0), ((9, 9), 2)],
        [
            ((1, 0), (2, 0), 0, 100, 0),  # agent 0 is 1 cell away, agent 1 is 17
            ((9, 8), (9, 7), 0, 100, 2),  # only agent 1 may serve it
            ((3, 0), (4, 0), 0, 100, 0),  # agent 0 from (2, 0): 1 cell; agent 1 from (9, 7): 13
        ],
    )
    assert greedy_routes(inst) == ((0, 2), (1,))


# --------------------------------------------------------------------------- solve_offline


def test_solve_offline__one_agent_two_tasks_exact(out_of_order: Instance) -> None:
    res = solve_offline(out_of_order, FAST)
    assert res.routes == ((1, 0),)
    assert res.travel == 10
    assert res.pickup.tolist() == [9, 1]
    assert res.complete.tolist() == [10, 8]
    assert res.lateness_sum == 0
    assert res.objective == 10.0
    assert res.solver_objective == 10.0
    assert res.status.startswith("ROUTING_")
    assert res.source == "solver"


def test_solve_offline__times_match_reference_sim(out_of_order: Instance) -> None:
    # Hungarian with K = 2, N = 1 serves task 1 then task 0, the offline order; no task waits
    # for its release, so the simulator's times are the offline ones.
    res = solve_offline(out_of_order, FAST)
    sim = run_online(out_of_order, "hungarian", lookahead=2, queue=1, max_steps=100)
    assert [t.pickup for t in sim.tasks] == res.pickup.tolist()
    assert [t.complete for t in sim.tasks] == res.complete.tolist()
    assert sim.distance == res.travel


def test_solve_offline__ability_respected() -> None:
    # The task is next to agent 0, but only agent 1 (ability 2, far corner) may serve it.
    inst = make_instance(
        [((0, 0), 0), ((9, 9), 2)],
        [((0, 1), (0, 2), 0, 100, 2)],
    )
    res = solve_offline(inst, FAST)
    assert res.agent.tolist() == [1]
    assert res.routes == ((), (0,))
    assert res.pickup.tolist() == [17]
    assert res.complete.tolist() == [18]
    assert res.travel == 18


def test_solve_offline__release_time_respected_and_relaxed() -> None:
    inst = make_instance([((0, 0), 0)], [((1, 0), (2, 0), 10, 100, 0)])
    res = solve_offline(inst, FAST)
    assert res.pickup.tolist() == [10]  # arrives at 1, waits on the start cell until 10
    assert res.complete.tolist() == [11]
    assert res.travel == 2
    # Online the agent cannot move before the task exists: assigned at 10, picked up at 11.
    sim = run_online(inst, "fifo", lookahead=1, queue=0, max_steps=100)
    assert (sim.tasks[0].pickup, sim.tasks[0].complete) == (11, 12)


def test_solve_offline__late_deadline_gives_lateness() -> None:
    # Earliest completion is 5 + 5 = 10 against a deadline of 7.
    inst = make_instance([((0, 0), 0)], [((5, 0), (5, 5), 0, 7, 0)])
    res = solve_offline(inst, FAST)
    assert res.complete.tolist() == [10]
    assert res.lateness_sum == 3
    assert res.objective == 13.0
    assert res.metrics["lateness_mean"] == 3.0
    assert res.metrics["late_rate"] == 1.0
    assert res.metrics["reward"] == -10 + 100 + 50 - 60
    heavy = solve_offline(inst, FAST, lateness_weight=2.0)
    assert heavy.objective == 16.0
    assert heavy.solver_objective == 16.0


def test_solve_offline__lateness_weight_trades_travel_for_punctuality() -> None:
    # Order a, b travels 10 but completes b at 10 (deadline 6); order b, a travels 14, on time.
    inst = make_instance(
        [((0, 0), 0)],
        [((1, 0), (2, 0), 0, 100, 0), ((0, 5), (0, 6), 0, 6, 0)],
    )
    cheap = solve_offline(inst, FAST, lateness_weight=0.0)
    assert cheap.routes == ((0, 1),)
    assert (cheap.travel, cheap.lateness_sum, cheap.objective) == (10, 4, 10.0)
    punctual = solve_offline(inst, FAST, lateness_weight=5.0)
    assert punctual.routes == ((1, 0),)
    assert (punctual.travel, punctual.lateness_sum, punctual.objective) == (14, 0, 14.0)


def brute_force_objective(inst: Instance, lateness_weight: float) -> float:
    """Best travel + w x lateness over every assignment and order (earliest times)."""

    def route_cost(j: int, route: tuple[int, ...]) -> float:
        pos, t, cost = inst.agent_pos[j], 0, 0.0
        for i in route:
            s, e = inst.task_start[i], inst.task_end[i]
            pickup = max(t + d(pos, s), int(inst.task_create[i]))
            t = pickup + d(s, e)
            cost += d(pos, s) + d(s, e) + lateness_weight * max(0, t - int(inst.task_deadline[i]))
            pos = e
        return cost

    a, m = inst.num_agents, inst.num_tasks
    best = math.inf
    for owner in itertools.product(range(a), repeat=m):
        if any(inst.agent_ability[owner[i]] < inst.task_ability[i] for i in range(m)):
            continue
        total = 0.0
        for j in range(a):
            mine = [i for i in range(m) if owner[i] == j]
            total += min(route_cost(j, perm) for perm in itertools.permutations(mine))
        best = min(best, total)
    return best


@SMALL
@given(
    cfg=st.tuples(
        st.integers(2, 5),
        st.integers(2, 5),
        st.integers(1, 2),
        st.integers(1, 4),
        st.integers(0, 10),
        st.integers(0, 10_000),
    )
)
def test_solve_offline__matches_brute_force_on_tiny_instances(
    cfg: tuple[int, int, int, int, int, int],
) -> None:
    inst = generated(cfg)
    res = solve_offline(inst, FAST)
    assert_feasible(inst, res)
    assert res.objective == pytest.approx(brute_force_objective(inst, 1.0))


def test_solve_offline__reproducible_with_solution_limit() -> None:
    inst = generate(EnvConfig(num_agents=4, num_tasks=20), 2, 0)
    first = solve_offline(inst, 30.0, seed=3, solution_limit=20)
    again = solve_offline(inst, 30.0, seed=3, solution_limit=20)
    assert first.routes == again.routes
    assert first.objective == again.objective


@pytest.mark.parametrize("agents", [4, 10])
def test_solve_offline__report_sizes_solve_within_time_limit(agents: int) -> None:
    inst = generate(EnvConfig(num_agents=agents, num_tasks=20), 0, 0)
    limit = 0.8
    res = solve_offline(inst, limit)
    assert res.status in {"ROUTING_SUCCESS", "ROUTING_PARTIAL_SUCCESS_LOCAL_OPTIMUM_NOT_REACHED"}
    assert res.solve_time_s <= limit + 0.7  # OR-Tools checks its clock between moves
    assert_feasible(inst, res)
    lb = lower_bound(inst)
    assert lb.travel_lb <= res.travel
    assert lb.objective_lb <= res.objective


@pytest.mark.parametrize("first_solution", ["greedy", "auto", "PATH_CHEAPEST_ARC"])
def test_solve_offline__first_solution_choices_are_feasible(first_solution: str) -> None:
    # 50 tasks: "auto" starts from the greedy schedule here.
    inst = generate(EnvConfig(num_agents=4, num_tasks=50), 1, 0)
    res = solve_offline(inst, 0.5, first_solution=first_solution)
    assert_feasible(inst, res)
    assert lower_bound(inst).objective_lb <= res.objective


def test_solve_offline__falls_back_to_greedy_when_solver_finds_nothing() -> None:
    # Cheapest insertion needs seconds for 200 tasks; a 1 ms limit stops it empty-handed.
    inst = generate(EnvConfig(num_agents=4, num_tasks=200), 1, 0)
    res = solve_offline(inst, 0.001, first_solution="PARALLEL_CHEAPEST_INSERTION")
    assert res.status == "ROUTING_FAIL_TIMEOUT"
    assert res.source == "greedy"
    assert res.routes == greedy_routes(inst)
    assert_feasible(inst, res)


def test_solve_offline__rejects_bad_arguments(out_of_order: Instance) -> None:
    with pytest.raises(ValueError, match="time_limit_s"):
        solve_offline(out_of_order, 0.0)
    with pytest.raises(ValueError, match="lateness_weight"):
        solve_offline(out_of_order, FAST, lateness_weight=-1.0)
    with pytest.raises(ValueError, match="first_solution"):
        solve_offline(out_of_order, FAST, first_solution="CHEAPEST")


# --------------------------------------------------------------------------- lower_bound


def test_lower_bound__hand_values(out_of_order: Instance) -> None:
    lb = lower_bound(out_of_order)
    assert lb.loaded == 1 + 7
    # Task 1 from the agent's cell (1 cell), task 0 from task 1's end (1 cell): tight here.
    assert lb.empty_lb == 2
    assert lb.predecessor.tolist() == [1 + 1, 0]  # column A + 1 = task 1's end; column 0
    assert lb.travel_lb == 10
    assert lb.norm_distance_lb == 10 / 8
    assert lb.lateness_lb == 0
    assert lb.objective_lb == 10.0


def test_lower_bound__respects_ability_and_bounds_lateness() -> None:
    # Agent 0 stands on the start but cannot serve; agent 1 is 17 cells away. Deadline 10:
    # the earliest completion is 17 + 1 = 18, so at least 8 steps late.
    inst = make_instance(
        [((0, 1), 0), ((9, 9), 2)],
        [((0, 1), (0, 2), 0, 10, 2)],
    )
    lb = lower_bound(inst, lateness_weight=2.0)
    assert lb.empty_lb == 17
    assert lb.travel_lb == 18
    assert lb.lateness_lb == 8
    assert lb.objective_lb == 18 + 2.0 * 8
    res = solve_offline(inst, FAST, lateness_weight=2.0)
    assert (res.travel, res.lateness_sum, res.objective) == (18, 8, lb.objective_lb)


def test_lower_bound__release_time_bounds_lateness() -> None:
    inst = make_instance([((0, 0), 0)], [((0, 0), (3, 0), 20, 21, 0)])
    assert lower_bound(inst).lateness_lb == 20 + 3 - 21


@SMALL
@given(cfg=small_configs)
def test_lower_bound__at_most_the_solver_schedule(cfg: tuple[int, int, int, int, int, int]) -> None:
    inst = generated(cfg)
    res = solve_offline(inst, 0.2)
    assert_feasible(inst, res)
    lb = lower_bound(inst)
    assert lb.travel_lb <= res.travel
    assert lb.lateness_lb <= res.lateness_sum
    assert lb.objective_lb <= res.objective + 1e-9
    assert lb.norm_distance_lb <= res.metrics["norm_distance"] + 1e-12


@pytest.mark.parametrize(("agents", "tasks", "seed"), [(4, 20, 0), (10, 20, 1), (3, 12, 2)])
@pytest.mark.parametrize(("lookahead", "queue"), [(1, 0), (5, 0), (5, 2)])
def test_lower_bound__at_most_every_online_dispatcher(
    agents: int, tasks: int, seed: int, lookahead: int, queue: int
) -> None:
    cfg = EnvConfig(num_agents=agents, num_tasks=tasks, lookahead=lookahead, queue=queue)
    inst = generate(cfg, seed, 0)
    lb = lower_bound(inst)
    for name in DISPATCHERS:
        sim = run_online(inst, name, lookahead, queue, max_steps=10 * cfg.horizon, seed=seed)
        assert sim.terminated, name
        lateness = sum(max(0, t.complete - t.deadline) for t in sim.tasks)
        assert lb.travel_lb <= sim.distance, name
        assert lb.lateness_lb <= lateness, name
        assert lb.norm_distance_lb <= sim.distance / lb.loaded, name
        assert lb.objective_lb <= sim.distance + lateness, name


# --------------------------------------------------------------------------- bound_summary


def test_bound_summary__json_ready_and_bracketed() -> None:
    inst = generate(EnvConfig(num_agents=4, num_tasks=10), 5, 0)
    summary = bound_summary(inst, time_limit_s=0.3)
    again = json.loads(json.dumps(summary, allow_nan=False))
    assert again == summary
    upper, lower, gap = summary["upper"], summary["lower"], summary["gap"]
    assert upper["source"] in {"solver", "greedy"}
    assert set(upper["metrics"]) >= {"reward", "norm_distance", "lateness_mean", "makespan"}
    assert lower["travel_lb"] <= upper["travel"]
    assert lower["objective_lb"] <= upper["objective"]
    assert gap["travel"] == upper["travel"] - lower["travel_lb"]
    assert gap["travel_rel"] == pytest.approx(gap["travel"] / upper["travel"])
    assert 0.0 <= gap["objective_rel"] < 1.0
    assert upper["metrics"]["norm_distance"] >= lower["norm_distance_lb"]
