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

from collections import Counter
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


# ----------------------------------------------------------------------------- parallel runs
#
# `make test` runs the suite with pytest-xdist (`-n 2 --dist loadgroup`): the tests are dealt
# out one by one to the workers, except those in one `xdist_group`, which go to one worker
# together. Each worker is a test session of its own, so a fixture shared by several tests
# (scope "module", "class" or "package": a demo with its browser, a Ray cluster, a pip-installed
# environment, a server the module's tests share) would be set up once per worker that gets one
# of them. Those tests are grouped here: all that use a package-scoped fixture go with their
# package, all that use a module- or class-scoped one with their module. (Session-scoped
# fixtures are per worker by design: free ports, temporary folders.) A test module may also
# name a group itself (`pytestmark = pytest.mark.xdist_group("…")`); that one is kept.

_WIDER = {"package": 2, "module": 1, "class": 1}


def _shared_fixture_group(item: pytest.Item) -> str | None:
    """The nodeid prefix whose tests share a fixture with ``item`` (``None``: none)."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    widest = 0
    for defs in info.name2fixturedefs.values():
        for fixturedef in defs:
            widest = max(widest, _WIDER.get(fixturedef.scope, 0))
    if widest == 0:
        return None
    module = item.nodeid.split("::", 1)[0]
    if widest == 2:  # a package's fixture: the tests of the package
        return module.rpartition("/")[0] or module
    return module


def _set_nodeid(item: pytest.Item, nodeid: str) -> None:
    if hasattr(item, "_id"):  # pytest 9: a structured NodeId
        from _pytest.nodeid import coerce_node_id

        item._id = coerce_node_id(nodeid)
    else:  # pytest 8
        item._nodeid = nodeid


def _unique_nodeids(items: list[pytest.Item]) -> None:
    """Give items that share a nodeid one of their own: their parent's nodeid and their name.

    pytest 9 builds a test function's nodeid from its function name and its parametrisation
    only, so schemathesis' tests (one per API operation, the operation in the name, no
    parametrisation) all get the same one (``test_fuzz_api.py::test_api_fuzz``). A serial run
    runs them all; pytest-xdist's ``loadgroup``/``loadfile``/``loadscope`` deal tests out by
    nodeid, so all but one of them would silently never run."""
    counts = Counter(item.nodeid for item in items)
    taken = set(counts)
    for item in items:
        if counts[item.nodeid] < 2 or item.parent is None:
            continue
        nodeid = f"{item.parent.nodeid}::{item.name}"
        n = 1
        while nodeid in taken:
            n += 1
            nodeid = f"{item.parent.nodeid}::{item.name}#{n}"
        taken.add(nodeid)
        _set_nodeid(item, nodeid)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    _unique_nodeids(items)
    for item in items:
        if item.get_closest_marker("xdist_group") is not None:
            continue
        group = _shared_fixture_group(item)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
