"""Live SPEC §4 metrics over the completed tasks, in steps of the service clock.

The definitions are those of SPEC §4 with times as (fractional) steps since the service's
epoch. ``reward`` follows §3: −1 per cell moved (the robots' odometers), +100 per completion,
−60 more if late, and +50 to each of the A robots of the team per completion (A = robots
registered now). ``norm_distance`` divides the cells moved by all robots by the loaded
distance of the completed tasks.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import func, select

from fleetbid.service.db.models import AMR, COMPLETED, REMOVED, TASK_STATES, Task
from fleetbid.service.schemas import MetricsPublic

if TYPE_CHECKING:
    from fleetbid.service.fleet import Fleet


def _opt(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


def _loaded(fleet: Fleet, r: Any) -> float:
    """A task's loaded distance: Manhattan in cells on the grid; on a layout the travel time
    of its route in steps (metres on lanes without a lower ``max_speed``)."""
    plan = fleet.plan
    a, b = plan.index(r.start_node), plan.index(r.end_node)
    if plan.floor is not None and a is not None and b is not None:
        return float(plan.floor.travel[a, b])
    return float(abs(r.start_x - r.end_x) + abs(r.start_y - r.end_y))


def live_metrics(fleet: Fleet) -> MetricsPublic:
    now = fleet.now()
    with fleet.session() as s:
        rows = s.execute(
            select(
                Task.create_at,
                Task.deadline,
                Task.assign_at,
                Task.complete_at,
                Task.start_x,
                Task.start_y,
                Task.end_x,
                Task.end_y,
                Task.start_node,
                Task.end_node,
            ).where(Task.status == COMPLETED)
        ).all()
        counts = dict.fromkeys(TASK_STATES, 0)
        for status, n in s.execute(select(Task.status, func.count()).group_by(Task.status)):
            counts[status] = int(n)
        travelled = float(s.scalar(select(func.coalesce(func.sum(AMR.distance), 0.0))) or 0.0)
        team = int(
            s.scalar(select(func.count()).select_from(AMR).where(AMR.status != REMOVED)) or 0
        )
    n = len(rows)
    arr = np.asarray(
        [[r.create_at, r.deadline, r.assign_at or r.create_at, r.complete_at] for r in rows],
        dtype=np.float64,
    ).reshape(n, 4)
    steps = (arr - fleet.epoch) / fleet.step_s
    create, deadline, assign, complete = steps.T
    loaded = float(sum(_loaded(fleet, r) for r in rows))
    delay = complete - deadline
    lead = complete - create
    late = delay > 0

    def mean(x: np.ndarray) -> float | None:
        return float(x.mean()) if n else None

    recent = arr[:, 3] >= now - 60.0
    window = min(60.0, max(now - fleet.started_at, 1e-9))
    reward = -travelled + 100.0 * n - 60.0 * float(late.sum()) + 50.0 * team * n
    return MetricsPublic(
        step_s=fleet.step_s,
        t=fleet.steps(now),
        completed=n,
        counts=counts,
        reward=reward if n else None,
        delay_mean=mean(delay),
        delay_sum=float(delay.sum()) if n else None,
        lateness_mean=mean(np.maximum(delay, 0.0)),
        late_rate=mean(late.astype(np.float64)),
        leadtime_mean=mean(lead),
        leadtime_sum=float(lead.sum()) if n else None,
        wait_mean=mean(assign - create),
        norm_distance=_opt(travelled / loaded) if n and loaded > 0 else None,
        makespan=float(complete.max()) if n else None,
        throughput_per_min=float(recent.sum()) * 60.0 / window,
        leadtime_mean_s=float((arr[:, 3] - arr[:, 0]).mean()) if n else None,
    )
