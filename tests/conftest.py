"""Shared builders for the dispatch-core and simulator tests.

The builders are session-scoped fixtures that return plain functions, so tests (including
Hypothesis tests, which refuse function-scoped fixtures) can build tiny hand-placed states:

- ``make_view(agents=[...], tasks=[...], ...)`` builds an :class:`AuctionView`;
- ``scenario(agents=[...], tasks=[...], grid=(W, H))`` builds an :class:`Instance` through the
  scenario-file validator (:func:`fleetbid.sim.generator.instance_from_scenario`);
- ``make_sim(inst, K, N, max_steps)`` builds a :class:`ReferenceSim`;
- ``task_ids(sim, indices)`` maps internal task indices to external ids.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

from fleetbid.core.types import AuctionView
from fleetbid.sim.generator import instance_from_scenario
from fleetbid.sim.reference import ReferenceSim
from fleetbid.sim.types import Instance

Cell = tuple[int, int]


def build_view(
    agents: Sequence[dict[str, Any]],
    tasks: Sequence[dict[str, Any]],
    *,
    grid: Cell = (10, 10),
    t: int = 0,
    queue_capacity: int = 0,
    slots: int | None = None,
    max_steps: int = 100,
) -> AuctionView:
    """An ``AuctionView`` from per-agent and per-task dicts.

    Agent keys: ``pos`` (effective position), ``ability`` (default 0), ``held`` (default 0),
    ``eligible`` (default ``held < queue_capacity + 1``). Task keys: ``start``, ``end`` (default
    the cell next to start), ``ability`` (default 0), ``deadline`` (default 50), ``create``
    (default 0). ``slots`` (K, default ``len(tasks)``) pads the look-ahead set with empty slots.
    """
    k = len(tasks) if slots is None else slots
    assert k >= len(tasks)
    held = np.asarray([a.get("held", 0) for a in agents], dtype=np.int64)
    eligible = np.asarray(
        [a.get("eligible", a.get("held", 0) < queue_capacity + 1) for a in agents], dtype=bool
    )
    valid = np.zeros(k, dtype=bool)
    start = np.zeros((k, 2), dtype=np.int64)
    end = np.zeros((k, 2), dtype=np.int64)
    ability = np.zeros(k, dtype=np.int64)
    deadline = np.zeros(k, dtype=np.int64)
    create = np.zeros(k, dtype=np.int64)
    for s, task in enumerate(tasks):
        valid[s] = True
        start[s] = task["start"]
        sx, sy = task["start"]
        end[s] = task.get("end", (sx + 1, sy) if sx + 1 < grid[0] else (sx - 1, sy))
        ability[s] = task.get("ability", 0)
        deadline[s] = task.get("deadline", 50)
        create[s] = task.get("create", 0)
    return AuctionView(
        grid=grid,
        t=t,
        queue_capacity=queue_capacity,
        agent_pos=np.asarray([a["pos"] for a in agents], dtype=np.int64).reshape(-1, 2),
        agent_ability=np.asarray([a.get("ability", 0) for a in agents], dtype=np.int64),
        agent_held=held,
        agent_eligible=eligible,
        slot_valid=valid,
        task_start=start,
        task_end=end,
        task_ability=ability,
        task_deadline=deadline,
        task_create=create,
        max_steps=max_steps,
    )


def build_scenario(
    agents: Sequence[tuple[Cell, int]],
    tasks: Sequence[dict[str, Any]],
    *,
    grid: Cell = (10, 10),
    name: str = "scripted",
) -> Instance:
    """An ``Instance`` from ``[(pos, ability), …]`` and task dicts, via the scenario validator.

    Task keys: ``start``, ``end``, ``create`` (default 0), ``deadline`` (default 1000),
    ``ability`` (default 0), ``id`` (default the task's position in the list).
    """
    data = {
        "grid": list(grid),
        "agents": [{"pos": list(pos), "ability": a} for pos, a in agents],
        "tasks": [
            {
                "id": task.get("id", i),
                "start": list(task["start"]),
                "end": list(task["end"]),
                "create": task.get("create", 0),
                "deadline": task.get("deadline", 1000),
                "ability": task.get("ability", 0),
            }
            for i, task in enumerate(tasks)
        ],
    }
    return instance_from_scenario(data, name=name)


def build_sim(
    inst: Instance, lookahead: int = 1, queue: int = 0, max_steps: int = 1000
) -> ReferenceSim:
    return ReferenceSim(inst, lookahead=lookahead, queue=queue, max_steps=max_steps)


def ids_of(sim: ReferenceSim, indices: Sequence[int]) -> list[int]:
    return [sim.tasks[i].id for i in indices]


@pytest.fixture(scope="session")
def make_view() -> Callable[..., AuctionView]:
    return build_view


@pytest.fixture(scope="session")
def scenario() -> Callable[..., Instance]:
    return build_scenario


@pytest.fixture(scope="session")
def make_sim() -> Callable[..., ReferenceSim]:
    return build_sim


@pytest.fixture(scope="session")
def task_ids() -> Callable[[ReferenceSim, Sequence[int]], list[int]]:
    return ids_of
