"""The offline reference of SPEC §5: a solver's best schedule and a provable lower bound.

The offline reference works on the full-information instance: every task, with its release
time (``create``) and its deadline, is known at ``t = 0``. It brackets the best any dispatcher
could do on one episode:

- **upper** (:func:`solve_offline`): the best schedule OR-Tools' routing solver finds within a
  time limit (never worse than a quick greedy schedule, :func:`greedy_routes`). It is a
  feasible offline schedule, so its cost is an upper bound on the offline optimum (not the
  optimum itself unless the search happened to prove it).
- **lower** (:func:`lower_bound`): a bound no schedule can beat, online or offline: loaded
  legs plus an assignment relaxation of the empty legs for travel, and a release-time bound for
  lateness.

Time model (matches :mod:`fleetbid.sim.reference`): all agents stand on their initial cells at
``t = 0``; one move per step along a Manhattan shortest path, so a leg from ``p`` to ``q`` takes
``d(p, q)`` steps and costs ``d(p, q)`` cells of travel. A task's pickup is the step the agent
stands on its start cell (never before ``create``); its completion is the step the agent arrives
on its end cell, ``complete = pickup + d(start, end)`` because an agent carries one load at a
time and heads straight for the end cell once loaded. Lateness is
``max(0, complete - deadline)``.

One relaxation of the online rules is deliberate: offline, an agent may travel toward a pickup
before the task is released and wait on its start cell (it knows the task is coming). The
online simulator cannot: an agent moves only for a task it holds, and holds it from ``create``
at the earliest. So offline pickups can be earlier than any online run could make them; the
reference is meant to bound, not to imitate. Travel is unaffected (waiting costs nothing).

Example::

    >>> from fleetbid.sim.generator import generate
    >>> from fleetbid.sim.types import EnvConfig
    >>> inst = generate(EnvConfig(num_agents=4, num_tasks=20), seed=0, episode=0)
    >>> summary = bound_summary(inst, time_limit_s=1.0)
    >>> summary["lower"]["travel_lb"] <= summary["upper"]["travel"]
    True
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from ortools.constraint_solver import pywrapcp, routing_enums_pb2
from scipy.optimize import linear_sum_assignment

from fleetbid.core.types import IntArray
from fleetbid.sim.metrics import episode_metrics
from fleetbid.sim.reference import COMPLETE_REWARD, LATE_PENALTY, MOVE_COST, TEAM_REWARD
from fleetbid.sim.types import Instance

#: OR-Tools costs are integers: arc costs are cells x COST_SCALE and the lateness coefficient is
#: ``round(lateness_weight x COST_SCALE)``, so weights are resolved to 1 / COST_SCALE.
COST_SCALE = 100

#: ``first_solution="auto"`` uses parallel cheapest insertion up to this many tasks, and the
#: greedy schedule as the first solution above it.
AUTO_INSERTION_MAX_TASKS = 40

Routes = tuple[tuple[int, ...], ...]


@dataclass(frozen=True)
class OfflineResult:
    """One offline schedule: which agent serves which tasks in which order, and when.

    Per-task arrays are in the instance's task order (queue order, index ``i``, not the id).
    ``objective``, ``travel`` and ``lateness_sum`` are recomputed from ``routes`` with the
    earliest feasible times (:func:`evaluate_routes`); ``solver_objective`` is OR-Tools' own
    value divided by :data:`COST_SCALE`, equal to ``objective`` when ``source`` is
    ``"solver"`` (a check that the routing model and the simulator's time model agree).
    """

    status: str  # OR-Tools' RoutingSearchStatus name, or "EVALUATED" for given routes
    source: str  # "solver", "greedy" (the solver found nothing better), or "given"
    objective: float  # travel + lateness_weight * lateness_sum
    travel: int  # total cells moved by all agents
    lateness_sum: int  # sum over tasks of max(0, complete - deadline)
    pickup: IntArray  # (M,) step the agent stands on the start cell, loaded
    complete: IntArray  # (M,) step the agent arrives on the end cell
    agent: IntArray  # (M,) serving agent
    routes: Routes  # (A,) per agent, task indices in service order
    metrics: dict[str, float]  # SPEC §4 names on this schedule (see offline_metrics)
    solve_time_s: float
    lateness_weight: float  # as the solver used it: a multiple of 1 / COST_SCALE
    solver_objective: float = math.nan


@dataclass(frozen=True)
class LowerBound:
    """Provable lower bounds for one instance (valid for every schedule, online or offline).

    ``travel_lb = loaded + empty_lb``; ``objective_lb = travel_lb + w * lateness_lb``. The
    ``norm_distance_lb`` holds for any run that completes every task (the SPEC §4 denominator is
    then ``loaded``).
    """

    loaded: int  # sum over tasks of d(start, end)
    empty_lb: int  # assignment relaxation of the empty legs
    travel_lb: int
    norm_distance_lb: float
    lateness_lb: int
    objective_lb: float
    lateness_weight: float
    predecessor: IntArray  # (M,) relaxation's predecessor: j < A agent j's cell, A + k task k's end


def _distance(inst: Instance, p: IntArray, q: IntArray) -> IntArray:
    """``d(p, q)``: Manhattan on the grid, the floor's travel time on a layout (SPEC §10)."""
    if inst.floor is not None:
        return inst.floor.distance(p, q)
    return np.abs(p - q).sum(axis=-1)


def _capable(inst: Instance) -> np.ndarray:
    """``(A, M)``: agent ``j`` can serve task ``i`` (``a_j >= r_i``)."""
    return inst.agent_ability[:, None] >= inst.task_ability[None, :]


# --------------------------------------------------------------------------- schedules


def offline_metrics(inst: Instance, travel: int, complete: IntArray) -> dict[str, float]:
    """SPEC §4 metrics of an offline schedule, through :func:`episode_metrics`.

    - ``reward`` follows the §3 rules: -1 per move, +100 per completion, -60 more if late, +50
      to each of the A agents per completion.
    - ``assign`` is taken as ``create`` (the offline schedule commits to every task up front;
      the earliest the online rules could assign it is its release), so ``wait_mean`` is 0.
    - ``steps`` is the makespan (an episode terminates at its last completion) and ``truncated``
      is 0: the offline schedule has no horizon.
    """
    late = int((complete > inst.task_deadline).sum())
    m, a = inst.num_tasks, inst.num_agents
    reward = MOVE_COST * travel + m * (COMPLETE_REWARD + a * TEAM_REWARD) + LATE_PENALTY * late
    return episode_metrics(
        reward=reward,
        distance=float(travel),
        start=inst.task_start,
        end=inst.task_end,
        create=inst.task_create,
        deadline=inst.task_deadline,
        assign=inst.task_create,
        complete=complete,
        steps=int(complete.max()) if m else 0,
        truncated=False,
        loaded=inst.task_lengths(),
    )


def evaluate_routes(
    inst: Instance,
    routes: Sequence[Sequence[int]],
    lateness_weight: float = 1.0,
    *,
    status: str = "EVALUATED",
    source: str = "given",
    solve_time_s: float = 0.0,
    solver_objective: float = math.nan,
) -> OfflineResult:
    """Schedule given routes with the earliest feasible times and score them.

    ``routes[j]`` lists the task indices agent ``j`` serves, in order. Each agent leaves its
    initial cell at ``t = 0``, goes to each start cell, waits there until ``create`` if it is
    early, and goes straight to the end cell. Earliest times minimise every completion time and
    hence the lateness of these routes; travel does not depend on times.

    Raises ``ValueError`` if a task is missing or served twice, or served by an agent without
    the ability.
    """
    a, m = inst.num_agents, inst.num_tasks
    if len(routes) != a:
        raise ValueError(f"routes: expected one route per agent ({a}), got {len(routes)}")
    capable = _capable(inst)
    pickup = np.full(m, -1, dtype=np.int64)
    complete = np.full(m, -1, dtype=np.int64)
    agent = np.full(m, -1, dtype=np.int64)
    travel = 0
    for j, route in enumerate(routes):
        pos = inst.agent_pos[j]
        t = 0
        for i in route:
            if not 0 <= i < m:
                raise ValueError(f"routes[{j}]: no task index {i} (M = {m})")
            if agent[i] >= 0:
                raise ValueError(f"routes[{j}]: task {i} is already served by agent {agent[i]}")
            if not capable[j, i]:
                raise ValueError(
                    f"routes[{j}]: agent {j} (ability {inst.agent_ability[j]}) cannot serve "
                    f"task {i} (ability {inst.task_ability[i]})"
                )
            empty = int(_distance(inst, pos, inst.task_start[i]))
            loaded = int(_distance(inst, inst.task_start[i], inst.task_end[i]))
            pickup[i] = max(t + empty, int(inst.task_create[i]))
            complete[i] = pickup[i] + loaded
            agent[i] = j
            travel += empty + loaded
            t = int(complete[i])
            pos = inst.task_end[i]
    missing = np.flatnonzero(agent < 0)
    if missing.size:
        raise ValueError(f"routes: tasks {missing.tolist()} are not served")
    lateness = int(np.maximum(complete - inst.task_deadline, 0).sum())
    return OfflineResult(
        status=status,
        source=source,
        objective=travel + lateness_weight * lateness,
        travel=travel,
        lateness_sum=lateness,
        pickup=pickup,
        complete=complete,
        agent=agent,
        routes=tuple(tuple(int(i) for i in r) for r in routes),
        metrics=offline_metrics(inst, travel, complete),
        solve_time_s=solve_time_s,
        lateness_weight=lateness_weight,
        solver_objective=solver_objective,
    )


# --------------------------------------------------------------------------- upper: the solver


def greedy_routes(inst: Instance, lateness_weight: float = 1.0) -> Routes:
    """A quick offline schedule: tasks in queue order, each appended to the capable agent's
    route where it adds the least ``empty leg + lateness_weight x lateness`` (ties: earliest
    completion, then lowest agent index)."""
    a, m = inst.num_agents, inst.num_tasks
    capable = _capable(inst)
    pos = inst.agent_pos.copy()
    free = np.zeros(a, dtype=np.int64)  # when each agent has finished its route so far
    routes: list[list[int]] = [[] for _ in range(a)]
    for i in range(m):
        start, end = inst.task_start[i], inst.task_end[i]
        empty = _distance(inst, pos, start)  # (A,)
        complete = np.maximum(free + empty, inst.task_create[i]) + _distance(inst, start, end)
        late = np.maximum(complete - inst.task_deadline[i], 0)
        cost = np.where(capable[:, i], empty + lateness_weight * late, np.inf)
        j = int(np.lexsort((np.arange(a), complete, cost))[0])
        routes[j].append(i)
        pos[j], free[j] = end, complete[j]
    return tuple(tuple(r) for r in routes)


def _horizon(inst: Instance) -> int:
    """A time capacity every sensible schedule fits in.

    One capable agent waiting at its cell until the last release and then serving every task in
    turn needs at most ``max create + (M + 1) (W + H - 2) + sum d(start, end)`` steps (each empty
    leg is at most the grid's diameter); the solver's schedules are no later than that.
    """
    diameter = inst.width + inst.height - 2 if inst.floor is None else inst.floor.span
    loaded = int(_distance(inst, inst.task_start, inst.task_end).sum())
    return int(inst.task_create.max()) + (inst.num_tasks + 1) * diameter + loaded + 1


def _allow_vehicles(routing: pywrapcp.RoutingModel, index: int, allowed: np.ndarray) -> None:
    """Only the vehicles marked in ``allowed`` (``(A,)`` bool) may visit ``index``.

    ``SetAllowedVehiclesForIndex`` is the routing library's way; some OR-Tools wheels (9.15)
    ship it without a Python conversion for its ``absl::Span`` argument, so it refuses every
    list. Removing the other vehicles from the node's vehicle variable is the same constraint
    (the node is mandatory, so its vehicle variable is never -1).
    """
    if allowed.all():
        return
    try:
        routing.SetAllowedVehiclesForIndex(np.flatnonzero(allowed).tolist(), index)
    except TypeError:
        routing.VehicleVar(index).RemoveValues(np.flatnonzero(~allowed).tolist())


def solve_offline(
    inst: Instance,
    time_limit_s: float = 2.0,
    lateness_weight: float = 1.0,
    seed: int = 0,
    *,
    solution_limit: int | None = None,
    first_solution: str = "auto",
) -> OfflineResult:
    """Best offline schedule OR-Tools' routing solver finds within ``time_limit_s``.

    Model (pickup and delivery with time windows, open routes):

    - one vehicle per agent, starting at the agent's initial cell; every route ends at one
      dummy node reached at zero cost, so routes end wherever the last delivery is;
    - a pickup node and a delivery node per task (``AddPickupAndDelivery``), on the same
      vehicle, pickup first; a ``load`` dimension of capacity 1 makes the delivery follow its
      pickup directly (an agent carries one load, SPEC §3);
    - arc cost and travel time both the Manhattan distance (one cell per step); a ``time``
      dimension starting at 0 with waiting (slack) allowed anywhere;
    - release: the pickup node's time is at least ``create``;
    - ability: only agents with ``a_j >= r_i`` may serve task ``i``
      (``SetAllowedVehiclesForIndex`` on both nodes, see :func:`_allow_vehicles`);
    - soft deadline: ``SetCumulVarSoftUpperBound`` on the delivery node with coefficient
      ``lateness_weight`` per step late.

    The objective is total travel + ``lateness_weight`` x total lateness. With no waiting the
    time at a delivery node equals the simulator's ``complete``.

    Search: a first solution, then guided local search until ``time_limit_s`` (or until
    ``solution_limit`` solutions, if given). ``first_solution`` is an OR-Tools
    ``FirstSolutionStrategy`` name, ``"greedy"`` (start from :func:`greedy_routes`), or
    ``"auto"``: parallel cheapest insertion up to :data:`AUTO_INSERTION_MAX_TASKS` tasks, the
    greedy start above (measured: insertion is slightly better on 20 tasks, far worse from
    about 100, where it leaves heavy lateness that the search cannot repair in seconds). The
    result is never worse than the greedy schedule: if the solver finds nothing better (or
    nothing at all within the limit), the greedy schedule is returned with ``source="greedy"``.

    Determinism: OR-Tools' search is deterministic for a fixed model and parameters, but a time
    limit stops it after however many moves the machine managed, so results may differ between
    runs on a loaded machine. Pass ``solution_limit`` (with a time limit generous enough not to
    bind) for a reproducible result on a given OR-Tools version. OR-Tools' routing search has
    no random seed of its own; ``seed`` shuffles the order in which tasks become nodes, which
    changes the search's tie-breaking, so several seeds act as independent restarts.

    ``solve_time_s`` is the wall time of the whole call (model building included).
    """
    t0 = time.perf_counter()
    if time_limit_s <= 0:
        raise ValueError(f"time_limit_s: must be > 0, got {time_limit_s}")
    if lateness_weight < 0:
        raise ValueError(f"lateness_weight: must be >= 0, got {lateness_weight}")
    strategies = routing_enums_pb2.FirstSolutionStrategy.Value
    known = ["auto", "greedy", *strategies.keys()]
    if first_solution not in known:
        raise ValueError(
            f"first_solution: expected 'auto', 'greedy' or an OR-Tools FirstSolutionStrategy "
            f"name, got {first_solution!r}"
        )
    a, m = inst.num_agents, inst.num_tasks
    capable = _capable(inst)
    if not capable.any(axis=0).all():
        bad = np.flatnonzero(~capable.any(axis=0)).tolist()
        raise ValueError(f"tasks {bad}: no agent has the required ability")
    coefficient = round(lateness_weight * COST_SCALE)
    weight = coefficient / COST_SCALE
    greedy = greedy_routes(inst, weight)
    if first_solution == "auto":
        first_solution = (
            "PARALLEL_CHEAPEST_INSERTION" if m <= AUTO_INSERTION_MAX_TASKS else "greedy"
        )

    # Nodes: 0..A-1 agent cells; A+2k pickup and A+2k+1 delivery of task order[k]; last the
    # dummy end. The seed only shuffles which task gets which node pair.
    order = np.random.default_rng(seed).permutation(m)
    pair_of = np.empty(m, dtype=np.int64)  # task -> k
    pair_of[order] = np.arange(m)
    c = inst.agent_pos.shape[1]  # 2 coordinates of a cell, 1 of a layout's node
    starts_ends = np.stack([inst.task_start[order], inst.task_end[order]], axis=1).reshape(-1, c)
    loc = np.concatenate([inst.agent_pos, starts_ends], axis=0)
    n = a + 2 * m + 1
    end_node = n - 1
    dist = np.zeros((n, n), dtype=np.int64)
    dist[: n - 1, : n - 1] = _distance(inst, loc[:, None, :], loc[None, :, :])

    manager = pywrapcp.RoutingIndexManager(n, a, list(range(a)), [end_node] * a)
    routing = pywrapcp.RoutingModel(manager)
    cost_cb = routing.RegisterTransitMatrix((dist * COST_SCALE).tolist())
    time_cb = routing.RegisterTransitMatrix(dist.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(cost_cb)

    horizon = _horizon(inst)
    routing.AddDimension(time_cb, horizon, horizon, True, "time")
    time_dim = routing.GetDimensionOrDie("time")
    demand = [0] * n
    for k in range(m):
        demand[a + 2 * k] = 1
        demand[a + 2 * k + 1] = -1
    load_cb = routing.RegisterUnaryTransitVector(demand)
    routing.AddDimension(load_cb, 0, 1, True, "load")

    solver = routing.solver()
    for k, i in enumerate(order.tolist()):
        pick = manager.NodeToIndex(a + 2 * k)
        drop = manager.NodeToIndex(a + 2 * k + 1)
        routing.AddPickupAndDelivery(pick, drop)
        solver.Add(routing.VehicleVar(pick) == routing.VehicleVar(drop))
        solver.Add(time_dim.CumulVar(pick) <= time_dim.CumulVar(drop))
        _allow_vehicles(routing, pick, capable[:, i])
        _allow_vehicles(routing, drop, capable[:, i])
        time_dim.CumulVar(pick).SetMin(int(inst.task_create[i]))
        if coefficient > 0:
            time_dim.SetCumulVarSoftUpperBound(drop, int(inst.task_deadline[i]), coefficient)

    params = pywrapcp.DefaultRoutingSearchParameters()
    if first_solution != "greedy":
        params.first_solution_strategy = strategies.Value(first_solution)
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    params.time_limit.FromMilliseconds(max(1, round(time_limit_s * 1000)))
    if solution_limit is not None:
        params.solution_limit = solution_limit

    if first_solution == "greedy":
        routing.CloseModelWithParameters(params)
        index_routes = [
            [manager.NodeToIndex(a + 2 * int(pair_of[i]) + leg) for i in route for leg in (0, 1)]
            for route in greedy
        ]
        initial = routing.ReadAssignmentFromRoutes(index_routes, True)
        solution = routing.SolveFromAssignmentWithParameters(initial, params)
    else:
        solution = routing.SolveWithParameters(params)
    status = routing_enums_pb2.RoutingSearchStatus.Value.Name(routing.status())

    fallback = evaluate_routes(inst, greedy, weight, status=status, source="greedy")
    if solution is None:
        return replace(fallback, solve_time_s=time.perf_counter() - t0)
    routes: list[tuple[int, ...]] = []
    for v in range(a):
        route: list[int] = []
        index = solution.Value(routing.NextVar(routing.Start(v)))
        while not routing.IsEnd(index):
            node = manager.IndexToNode(index)
            if (node - a) % 2 == 0:  # pickup node
                route.append(int(order[(node - a) // 2]))
            index = solution.Value(routing.NextVar(index))
        routes.append(tuple(route))
    found = evaluate_routes(
        inst,
        routes,
        weight,
        status=status,
        source="solver",
        solver_objective=solution.ObjectiveValue() / COST_SCALE,
    )
    best = found if found.objective <= fallback.objective else fallback
    return replace(best, solve_time_s=time.perf_counter() - t0)


# --------------------------------------------------------------------------- lower bound


def lower_bound(inst: Instance, lateness_weight: float = 1.0) -> LowerBound:
    """Provable lower bounds on travel, lateness and the objective of any schedule.

    **Travel.** Every schedule, online or offline, moves each served task's agent from the
    start cell to the end cell (``d(start, end)`` cells, the loaded leg) and, before that, from
    wherever the agent was to the start cell (the empty leg). That "wherever" is the agent's
    initial cell if the task is the agent's first, or the end cell of the task it served just
    before. So a schedule gives every task ``i`` a *predecessor*: some agent's initial cell
    (only an agent able to serve ``i``; each agent's cell precedes at most one task, its first)
    or another task's end cell (each end precedes at most one task, the next one on the same
    agent; never ``i``'s own). These predecessors are distinct, so they form an assignment of
    the ``M`` tasks to the ``A + M`` candidate cells, and the schedule's empty legs cost at
    least ``d(predecessor, start)`` each (a move covers one cell; detours and waiting only add).
    The cheapest such assignment (``linear_sum_assignment`` on the ``M x (A + M)`` cost
    matrix) therefore costs no more than the empty legs of any schedule. It is a relaxation:
    it may pick cycles of tasks no agent starts, and ignores time. Requiring an agent able to
    serve both ends of a task-to-task pair would add nothing: every task is servable, so the
    fleet's top ability already serves any pair.

    **Lateness.** Agent ``j`` stands on its initial cell at ``t = 0`` and moves one cell per
    step, so it cannot stand on task ``i``'s start before ``d(p_j, start_i)``; no pickup happens
    before ``create_i``; the end cell is ``d(start_i, end_i)`` moves after the pickup. Hence
    ``complete_i >= max(create_i, min over capable j of d(p_j, start_i)) + d(start_i, end_i)``
    and the lateness of each task is at least that minus the deadline (floored at 0), whatever
    the other tasks do. Summing per-task bounds is valid because lateness is a sum.

    **Objective.** ``travel + w x lateness`` with ``w >= 0`` is at least the sum of the bounds.

    **norm_distance** (SPEC §4) of a run that completes every task is its travel over
    ``loaded``, so at least ``travel_lb / loaded``.
    """
    if lateness_weight < 0:
        raise ValueError(f"lateness_weight: must be >= 0, got {lateness_weight}")
    m = inst.num_tasks
    capable = _capable(inst)  # (A, M)
    loaded_legs = _distance(inst, inst.task_start, inst.task_end)  # (M,)
    loaded = int(loaded_legs.sum())

    from_agent = _distance(inst, inst.agent_pos[None, :, :], inst.task_start[:, None, :])  # (M, A)
    from_end = _distance(inst, inst.task_end[None, :, :], inst.task_start[:, None, :])  # (M, M)
    cost = np.concatenate([from_agent, from_end], axis=1).astype(np.float64)
    forbid = np.concatenate([~capable.T, np.eye(m, dtype=bool)], axis=1)
    # Forbidden pairs cost more than any whole assignment of allowed ones, so the optimum uses
    # none whenever a feasible assignment exists (and one does: any schedule gives one).
    big = float(cost.max() + 1) * (m + 1)
    rows, cols = linear_sum_assignment(np.where(forbid, big, cost))
    if forbid[rows, cols].any():
        raise ValueError("no feasible predecessor assignment: some task has no capable agent")
    predecessor = np.empty(m, dtype=np.int64)
    predecessor[rows] = cols
    empty_lb = int(cost[rows, cols].sum())
    travel_lb = loaded + empty_lb

    reach = np.where(capable.T, from_agent, np.iinfo(np.int64).max).min(axis=1)  # (M,)
    earliest_complete = np.maximum(inst.task_create, reach) + loaded_legs
    lateness_lb = int(np.maximum(earliest_complete - inst.task_deadline, 0).sum())
    return LowerBound(
        loaded=loaded,
        empty_lb=empty_lb,
        travel_lb=travel_lb,
        norm_distance_lb=travel_lb / loaded,
        lateness_lb=lateness_lb,
        objective_lb=travel_lb + lateness_weight * lateness_lb,
        lateness_weight=lateness_weight,
        predecessor=predecessor,
    )


# --------------------------------------------------------------------------- summary


def _rel_gap(upper: float, lower: float) -> float:
    """``(upper - lower) / upper``, the usual optimality gap (0 when both are 0)."""
    if upper == 0:
        return 0.0
    return (upper - lower) / upper


def bound_summary(
    inst: Instance,
    time_limit_s: float = 2.0,
    lateness_weight: float = 1.0,
    seed: int = 0,
) -> dict[str, Any]:
    """Upper and lower offline references of one instance, JSON-ready.

    ``gap`` holds absolute (``upper - lower``) and relative (``(upper - lower) / upper``) gaps
    for travel and for the objective: the offline optimum lies in ``[lower, upper]``, and it is
    at most ``rel`` below ``upper``.
    """
    res = solve_offline(inst, time_limit_s, lateness_weight, seed)
    lb = lower_bound(inst, res.lateness_weight)
    return {
        "instance": inst.name,
        "num_agents": inst.num_agents,
        "num_tasks": inst.num_tasks,
        "time_limit_s": time_limit_s,
        "lateness_weight": res.lateness_weight,
        "seed": seed,
        "upper": {
            "status": res.status,
            "source": res.source,
            "objective": res.objective,
            "travel": res.travel,
            "lateness_sum": res.lateness_sum,
            "solve_time_s": res.solve_time_s,
            "metrics": res.metrics,
        },
        "lower": {
            "loaded": lb.loaded,
            "travel_lb": lb.travel_lb,
            "norm_distance_lb": lb.norm_distance_lb,
            "lateness_lb": lb.lateness_lb,
            "objective_lb": lb.objective_lb,
        },
        "gap": {
            "travel": res.travel - lb.travel_lb,
            "travel_rel": _rel_gap(res.travel, lb.travel_lb),
            "objective": res.objective - lb.objective_lb,
            "objective_rel": _rel_gap(res.objective, lb.objective_lb),
        },
    }
