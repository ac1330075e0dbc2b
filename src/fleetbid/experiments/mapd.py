"""The multi-agent pickup and delivery (MAPD) benchmark of the PIBT paper, run by fleetbid.

The setting (Okumura et al., AIJ 2022, §6; reference implementation Kei18/pibt2, whose code
fixes the details below) on the MAPD warehouse (``mapd-warehouse``: ``warehouse.map`` +
``.pd``):

- **Tasks** appear ``task_frequency`` per step from step 0 (a frequency below 1: one task
  with that probability each step), until ``tasks`` exist. Pickup and delivery are drawn
  uniformly, independently, from the pickup and the delivery cells of the ``.pd`` marks
  (``p``/``s``/``a`` and ``d``/``s``/``a``), redrawn while equal. A task created at step ``t``
  can be assigned and served from step ``t`` on.
- **Robots** start on distinct endpoints (``e`` cells, the layout's park stations), drawn at
  random; more robots than endpoints start on further free cells (pibt2 refuses that case).
  Every robot can serve every task (one ability level), there are no deadlines.
- **Service time** of a task: its completion step minus its appearance step (fleetbid's
  ``leadtime_mean`` = ``service_time``); a completion at step ``t`` counts as ``t + 1``, as a
  pickup does. **Throughput**: tasks completed per 1000 steps; **makespan**: the last
  completion; **planning time**: the traffic planner's time per step, and the dispatcher's.
- **Assignment**: the paper's free robots each head for the nearest unassigned pickup and take
  the task on arriving there. fleetbid instead runs one of its dispatchers (SPEC §5) every step
  on the first ``K`` queued tasks with individual queue ``N``, and the PIBT planner of
  :mod:`fleetbid.core.traffic` moves the fleet (``traffic = on``).

>>> from fleetbid.core.floor import floor_of
>>> inst = mapd_instance(floor_of("mapd-warehouse"), agents=10, tasks=5, seed=0)
>>> inst.task_create.tolist(), len(set(inst.agent_pos[:, 0].tolist()))
([0, 1, 2, 3, 4], 10)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.dispatchers import get_dispatcher
from fleetbid.core.floor import Floor
from fleetbid.sim.generator import distinct_homes
from fleetbid.sim.metrics import reference_metrics
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import Instance

__all__ = ["MapdSetup", "arrival_steps", "mapd_instance", "run_mapd"]

MAPD_STREAM = 0x4D415044  # "MAPD": the instance's random stream


def arrival_steps(tasks: int, task_frequency: float, rng: np.random.Generator) -> np.ndarray:
    """The step each task appears at: ``int(task_frequency)`` per step from step 0, or one with
    probability ``task_frequency`` per step when it is below 1 (pibt2's rule)."""
    if not (math.isfinite(task_frequency) and task_frequency > 0):
        raise ConfigError("task_frequency", f"must be > 0, got {task_frequency}")
    out: list[int] = []
    t = 0
    while len(out) < tasks:
        n = int(task_frequency)
        if task_frequency < 1 and rng.random() < task_frequency:
            n = 1
        out.extend([t] * min(n, tasks - len(out)))
        t += 1
    return np.asarray(out, dtype=np.int64)


def mapd_instance(
    floor: Floor, agents: int, tasks: int = 500, task_frequency: float = 1.0, seed: int = 0
) -> Instance:
    """One MAPD instance (see the module) on ``floor``."""
    if agents < 1:
        raise ConfigError("agents", f"must be >= 1, got {agents}")
    if tasks < 1:
        raise ConfigError("tasks", f"must be >= 1, got {tasks}")
    rng = np.random.default_rng([int(seed), MAPD_STREAM])
    homes = distinct_homes(floor, agents, rng)
    create = arrival_steps(tasks, task_frequency, rng)
    starts, ends = floor.starts, floor.ends
    if starts.size == 1 and ends.size == 1 and starts[0] == ends[0]:
        raise ConfigError("layout", "needs two distinct task cells")
    start = np.empty(tasks, dtype=np.int64)
    end = np.empty(tasks, dtype=np.int64)
    for i in range(tasks):
        while True:
            p = int(starts[rng.integers(0, starts.size)])
            d = int(ends[rng.integers(0, ends.size)])
            if p != d:
                break
        start[i], end[i] = p, d
    deadline = create + floor.travel[start, end]  # MAPD has no deadlines: no slack at all
    return Instance(
        width=0,
        height=0,
        agent_pos=homes.astype(np.int64).reshape(-1, 1),
        agent_ability=np.zeros(agents, dtype=np.int64),
        task_id=np.arange(tasks, dtype=np.int64),
        task_start=start.reshape(-1, 1),
        task_end=end.reshape(-1, 1),
        task_create=create,
        task_deadline=deadline.astype(np.int64),
        task_ability=np.zeros(tasks, dtype=np.int64),
        name=f"mapd_{floor.map_id}_{agents}A{tasks}T",
        floor=floor,
    )


@dataclass(frozen=True)
class MapdSetup:
    """One MAPD run: the floor, fleet size, task stream, dispatcher and its K and N."""

    floor: Floor
    agents: int = 50
    tasks: int = 500
    task_frequency: float = 1.0
    dispatcher: str = "hungarian"
    lookahead: int = 50
    queue: int = 0
    max_steps: int = 3000
    seed: int = 0
    staging: int | None = None  # staging spots for idle robots (None: half the fleet)


def run_mapd(setup: MapdSetup) -> dict[str, Any]:
    """One MAPD episode; its metrics (SPEC §4 and §10), planning and dispatch time per step
    (median, p99 and max, milliseconds) and the configuration."""
    inst = mapd_instance(setup.floor, setup.agents, setup.tasks, setup.task_frequency, setup.seed)
    bidder = get_dispatcher(setup.dispatcher)
    rng = np.random.default_rng([setup.seed, 1])
    sim = ReferenceSim(
        inst,
        setup.lookahead,
        setup.queue,
        setup.max_steps,
        traffic=True,
        traffic_seed=setup.seed,
        staging=setup.staging,
    )
    dispatch: list[float] = []
    while not sim.done:
        began = time.perf_counter()
        bids = bidder(sim.view(), rng)
        dispatch.append(time.perf_counter() - began)
        sim.step(bids)
    metrics = reference_metrics(sim)

    def ms(values: list[float]) -> dict[str, float]:
        a = np.asarray(values, dtype=np.float64) * 1e3
        return {
            "median": float(np.median(a)),
            "p99": float(np.percentile(a, 99)),
            "max": float(a.max()),
        }

    both = [p + d for p, d in zip(sim.plan_seconds, dispatch, strict=True)]
    return {
        "config": {
            "layout": setup.floor.source,
            "agents": setup.agents,
            "tasks": setup.tasks,
            "task_frequency": setup.task_frequency,
            "dispatcher": setup.dispatcher,
            "lookahead": setup.lookahead,
            "queue": setup.queue,
            "max_steps": setup.max_steps,
            "seed": setup.seed,
            "staging": sim.traffic.spots.size if sim.traffic is not None else 0,
        },
        "service_time": metrics["service_time"],
        "throughput": metrics["throughput"],
        "makespan": metrics["makespan"],
        "completed": int(metrics["completed"]),
        "steps": int(metrics["steps"]),
        "truncated": bool(metrics["truncated"]),
        "wait_steps_mean": metrics["wait_steps_mean"],
        "conflicts": int(metrics["conflicts"]),
        "events": len(sim.events),
        "plan_ms": ms(sim.plan_seconds),
        "dispatch_ms": ms(dispatch),
        "step_ms": ms(both),
    }
