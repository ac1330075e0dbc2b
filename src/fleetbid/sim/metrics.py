"""Episode metrics of SPEC §4 and their aggregation over episodes."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import stats

from fleetbid.contracts.runs import EPISODE_METRICS, TRAFFIC_METRICS
from fleetbid.core.traffic import count_conflicts
from fleetbid.sim.reference import ReferenceSim

METRICS: tuple[str, ...] = EPISODE_METRICS  # the §4 names, as the run files store them


def episode_metrics(
    *,
    reward: float,
    distance: float,
    start: npt.ArrayLike,
    end: npt.ArrayLike,
    create: npt.ArrayLike,
    deadline: npt.ArrayLike,
    assign: npt.ArrayLike,
    complete: npt.ArrayLike,
    steps: int,
    truncated: bool,
    loaded: npt.ArrayLike | None = None,
) -> dict[str, float]:
    """SPEC §4 (and §10's ``throughput``, ``service_time``) over the completed tasks ``C``
    (``complete >= 0``).

    ``loaded`` is each task's ``d(start, end)``; None: the Manhattan distance of the cells
    ``start`` and ``end`` (the report's grid). Means over an empty ``C`` are NaN;
    ``norm_distance`` is NaN when ``C`` is empty; ``throughput`` is tasks completed per 1000
    steps (0 for an episode of no steps).
    """
    complete_a = np.asarray(complete, dtype=np.int64)
    done = complete_a >= 0
    n = int(done.sum())
    c = complete_a[done]
    dl = np.asarray(deadline, dtype=np.int64)[done]
    cr = np.asarray(create, dtype=np.int64)[done]
    asg = np.asarray(assign, dtype=np.int64)[done]
    if loaded is None:
        legs = np.abs(np.asarray(start)[done] - np.asarray(end)[done]).sum(axis=-1)
    else:
        legs = np.asarray(loaded, dtype=np.int64)[done]
    delay = c - dl
    lead = c - cr

    def mean(x: np.ndarray) -> float:
        return float(x.mean()) if n else math.nan

    return {
        "reward": float(reward),
        "delay_mean": mean(delay),
        "delay_sum": float(delay.sum()),
        "lateness_mean": mean(np.maximum(delay, 0)),
        "late_rate": mean((delay > 0).astype(np.float64)),
        "leadtime_mean": mean(lead),
        "leadtime_sum": float(lead.sum()),
        "wait_mean": mean(asg - cr),
        "norm_distance": float(distance / legs.sum()) if n and legs.sum() > 0 else math.nan,
        "makespan": float(c.max()) if n else math.nan,
        "completed": float(n),
        "steps": float(steps),
        "truncated": float(bool(truncated)),
        "throughput": 1000.0 * n / steps if steps > 0 else 0.0,
        "service_time": mean(lead),
    }


def reference_metrics(sim: ReferenceSim) -> dict[str, float]:
    """§4 metrics of a finished (or truncated) reference episode; with traffic on also §10's
    ``wait_steps_mean`` and ``conflicts`` (the replay checker run over the episode's moves)."""
    tasks = sim.tasks
    out = episode_metrics(
        reward=float(sim.reward.sum()),
        distance=float(sim.distance),
        start=[t.start for t in tasks],
        end=[t.end for t in tasks],
        create=[t.create for t in tasks],
        deadline=[t.deadline for t in tasks],
        assign=[t.assign for t in tasks],
        complete=[t.complete for t in tasks],
        steps=sim.t,
        truncated=sim.truncated,
        loaded=sim.loaded_lengths(),
    )
    if sim.traffic is not None and sim.floor is not None:
        out["wait_steps_mean"] = sim.wait_steps / sim.completed if sim.completed else math.nan
        out["conflicts"] = float(count_conflicts(sim.floor, np.asarray(sim.positions)).total)
    return out


def summarize(per_episode: Sequence[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Per metric: mean, and the 95% confidence interval of the mean over episodes (Student t)."""
    out: dict[str, dict[str, float]] = {}
    extra = [m for m in TRAFFIC_METRICS if per_episode and m in per_episode[0]]
    for name in (*METRICS, *extra):
        values = np.asarray([ep[name] for ep in per_episode], dtype=np.float64)
        values = values[~np.isnan(values)]
        n = values.size
        if n == 0:
            out[name] = {"mean": math.nan, "ci95": math.nan, "n": 0}
            continue
        mean = float(values.mean())
        if n > 1:
            sem = float(values.std(ddof=1) / math.sqrt(n))
            half = float(stats.t.ppf(0.975, n - 1) * sem)
        else:
            half = math.nan
        out[name] = {"mean": mean, "ci95": half, "n": n}
    return out


def means(per_episode: Sequence[dict[str, float]]) -> dict[str, float]:
    """Mean of each metric over episodes (NaN episodes left out)."""
    return {k: v["mean"] for k, v in summarize(per_episode).items()}
