"""Episode generator and scenario files (SPEC §2).

Episode ``e`` of seed ``s`` is fully determined by ``(s, e)`` (common random numbers): the
initial positions come from the stream ``(s, e, 0)`` and the task set from ``(s, e, 1)``, so
every dispatcher sees the same episode, and the report preset can keep one task set while
drawing fresh positions (``task_episode``).

On a layout (SPEC §10) robots start on distinct ``park`` stations (every node when the layout
has none; shared only when the fleet outnumbers them) and tasks go from a uniform ``pickup``/
``both`` station to a uniform other ``drop``/``both`` station; the streams are the same.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fleetbid.contracts.errors import ConfigError
from fleetbid.core.floor import Floor, floor_of
from fleetbid.core.layout import UNREACHABLE, LayoutError
from fleetbid.sim.types import EnvConfig, Instance

POSITION_STREAM = 0
TASK_STREAM = 1
ABILITY_STREAM = 2


def agent_abilities(cfg: EnvConfig, seed: int) -> np.ndarray:
    """Default ``j mod 3``; an explicit list; or ``random`` (per seed, fixed over episodes)."""
    if cfg.abilities is None:
        return np.arange(cfg.num_agents, dtype=np.int64) % 3
    if isinstance(cfg.abilities, str):
        rng = np.random.default_rng([seed, ABILITY_STREAM])
        return rng.integers(0, 3, size=cfg.num_agents, dtype=np.int64)
    return np.asarray(cfg.abilities, dtype=np.int64)


def arrival_times(cfg: EnvConfig, rng: np.random.Generator) -> np.ndarray:
    """Creation steps: ``n_initial`` at t = 0, then Poisson(rate) per step until M exist."""
    times = [0] * cfg.n_initial
    t = 0
    rate = cfg.rate  # once: on a layout it is a mean over the floor's station pairs
    while len(times) < cfg.num_tasks:
        t += 1
        n = int(rng.poisson(rate))
        times.extend([t] * min(n, cfg.num_tasks - len(times)))
    return np.asarray(times, dtype=np.int64)


def generate(
    cfg: EnvConfig, seed: int, episode: int = 0, task_episode: int | None = None
) -> Instance:
    """Episode ``episode`` of ``seed``; ``task_episode`` (if given) fixes the task set instead."""
    te = episode if task_episode is None else task_episode
    abilities = agent_abilities(cfg, seed)
    floor = cfg.floor
    if floor is not None:
        return _generate_on_floor(cfg, floor, seed, episode, te, abilities)
    pos_rng = np.random.default_rng([seed, episode, POSITION_STREAM])
    cells = cfg.width * cfg.height
    flat = pos_rng.integers(0, cells, size=cfg.num_agents)
    agent_pos = np.stack([flat % cfg.width, flat // cfg.width], axis=-1).astype(np.int64)

    rng = np.random.default_rng([seed, te, TASK_STREAM])
    m = cfg.num_tasks
    create = arrival_times(cfg, rng)
    start_flat = rng.integers(0, cells, size=m)
    end_flat = rng.integers(0, cells - 1, size=m)
    end_flat = end_flat + (end_flat >= start_flat)  # uniform over cells other than start
    start = np.stack([start_flat % cfg.width, start_flat // cfg.width], axis=-1)
    end = np.stack([end_flat % cfg.width, end_flat // cfg.width], axis=-1)
    ability = abilities[rng.integers(0, cfg.num_agents, size=m)]
    slack = rng.integers(cfg.slack_min, cfg.slack_max + 1, size=m)
    deadline = create + np.abs(start - end).sum(axis=-1) + slack
    return Instance(
        width=cfg.width,
        height=cfg.height,
        agent_pos=agent_pos,
        agent_ability=abilities.copy(),
        task_id=np.arange(m, dtype=np.int64),
        task_start=start.astype(np.int64),
        task_end=end.astype(np.int64),
        task_create=create,
        task_deadline=deadline.astype(np.int64),
        task_ability=ability.astype(np.int64),
        name=cfg.run_name,
    )


def _generate_on_floor(
    cfg: EnvConfig, floor: Floor, seed: int, episode: int, te: int, abilities: np.ndarray
) -> Instance:
    pos_rng = np.random.default_rng([seed, episode, POSITION_STREAM])
    homes = floor.homes
    spread = homes.size >= cfg.num_agents
    if cfg.traffic and not spread:
        agent_pos = distinct_homes(floor, cfg.num_agents, pos_rng)
    else:
        agent_pos = pos_rng.choice(homes, size=cfg.num_agents, replace=not spread)

    rng = np.random.default_rng([seed, te, TASK_STREAM])
    m = cfg.num_tasks
    create = arrival_times(cfg, rng)
    starts, ends = floor.starts, floor.ends
    start = starts[rng.integers(0, starts.size, size=m)]
    end = np.empty(m, dtype=np.int64)
    for i in range(m):  # uniform over the end stations other than the start
        others = ends[ends != start[i]]
        if not others.size:
            raise LayoutError(f"layout {floor.map_id!r}", "a task needs two distinct stations")
        end[i] = others[rng.integers(0, others.size)]
    ability = abilities[rng.integers(0, cfg.num_agents, size=m)]
    slack = rng.integers(cfg.slack_min, cfg.slack_max + 1, size=m)
    deadline = create + floor.travel[start, end] + slack
    return Instance(
        width=0,
        height=0,
        agent_pos=agent_pos.astype(np.int64).reshape(-1, 1),
        agent_ability=abilities.copy(),
        task_id=np.arange(m, dtype=np.int64),
        task_start=start.reshape(-1, 1),
        task_end=end.reshape(-1, 1),
        task_create=create,
        task_deadline=deadline.astype(np.int64),
        task_ability=ability.astype(np.int64),
        name=cfg.run_name,
        floor=floor,
    )


def traffic_seed(seed: int, episode: int) -> int:
    """The traffic planner's seed of episode ``episode`` of ``seed`` (its tie-breakers)."""
    return int(seed) * 1_000_003 + int(episode)


def distinct_homes(floor: Floor, num_agents: int, rng: np.random.Generator) -> np.ndarray:
    """``num_agents`` distinct start nodes for traffic on: the homes (park stations) drawn
    without replacement, and when there are too few, every home and then nodes drawn from
    those that are no task station, then from the task stations (always in the part of the
    floor that reaches every pickup)."""
    if floor.homes.size >= num_agents:
        return rng.choice(floor.homes, size=num_agents, replace=False)
    reach = np.flatnonzero((floor.travel[:, floor.starts] < UNREACHABLE).all(axis=1))
    others = np.setdiff1d(reach, floor.homes)
    tasks = np.union1d(floor.starts, floor.ends)
    plain, marked = np.setdiff1d(others, tasks), np.intersect1d(others, tasks)
    need = num_agents - floor.homes.size
    if need > plain.size + marked.size:
        raise ConfigError(
            "agents",
            f"{num_agents} robots do not fit on the {reach.size} nodes of layout "
            f"{floor.map_id!r} (with traffic on each node holds one robot)",
        )
    extra = rng.permutation(plain)[:need]
    if extra.size < need:
        extra = np.concatenate([extra, rng.permutation(marked)[: need - extra.size]])
    return rng.permutation(np.concatenate([floor.homes, extra]))


# --------------------------------------------------------------------------- scenario files


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(where, f"expected an integer, got {json.dumps(value)[:80]}")
    if abs(value) >= 2**53:  # the arrays are int64; times and ids this large are no scenario
        raise ConfigError(where, f"integer out of range, got {value}")
    return value


def _cell(value: Any, where: str, width: int, height: int) -> tuple[int, int]:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ConfigError(where, f"expected a cell [x, y], got {json.dumps(value)[:80]}")
    x, y = _int(value[0], f"{where}[0]"), _int(value[1], f"{where}[1]")
    if not (0 <= x < width and 0 <= y < height):
        raise ConfigError(where, f"cell [{x}, {y}] is outside the {width} x {height} grid")
    return x, y


def _field(obj: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in obj:
        raise ConfigError(f"{where}.{key}", "missing")
    return obj[key]


def instance_from_scenario(data: Any, name: str = "scenario") -> Instance:
    """Validate a parsed scenario (SPEC §2) and build its instance.

    Raises ``ConfigError`` naming the offending field.
    """
    if not isinstance(data, Mapping):
        raise ConfigError("scenario", "expected a JSON object with grid, agents and tasks")
    if "layout" in data:
        return _layout_scenario(data, name)
    grid = _field(data, "grid", "scenario")
    if not isinstance(grid, Sequence) or isinstance(grid, str) or len(grid) != 2:
        raise ConfigError("grid", f"expected [W, H], got {json.dumps(grid)[:80]}")
    width, height = _int(grid[0], "grid[0]"), _int(grid[1], "grid[1]")
    if width < 1 or height < 1 or width * height < 2:
        raise ConfigError("grid", f"needs W, H >= 1 and at least 2 cells, got [{width}, {height}]")

    agents = _field(data, "agents", "scenario")
    if not isinstance(agents, Sequence) or isinstance(agents, str) or not agents:
        raise ConfigError("agents", "expected a non-empty list")
    pos, abil = [], []
    for j, agent in enumerate(agents):
        where = f"agents[{j}]"
        if not isinstance(agent, Mapping):
            raise ConfigError(where, "expected an object with pos and ability")
        pos.append(_cell(_field(agent, "pos", where), f"{where}.pos", width, height))
        a = _int(_field(agent, "ability", where), f"{where}.ability")
        if a not in (0, 1, 2):
            raise ConfigError(f"{where}.ability", f"must be 0, 1 or 2, got {a}")
        abil.append(a)

    tasks = _field(data, "tasks", "scenario")
    if not isinstance(tasks, Sequence) or isinstance(tasks, str) or not tasks:
        raise ConfigError("tasks", "expected a non-empty list")
    top = max(abil)
    seen: dict[int, int] = {}
    rows = []
    for i, task in enumerate(tasks):
        where = f"tasks[{i}]"
        if not isinstance(task, Mapping):
            raise ConfigError(where, "expected an object")
        tid = _int(_field(task, "id", where), f"{where}.id")
        if tid in seen:
            raise ConfigError(f"{where}.id", f"duplicate id {tid} (also tasks[{seen[tid]}])")
        seen[tid] = i
        start = _cell(_field(task, "start", where), f"{where}.start", width, height)
        end = _cell(_field(task, "end", where), f"{where}.end", width, height)
        if start == end:
            raise ConfigError(f"{where}.end", f"equals start {list(start)}")
        create = _int(_field(task, "create", where), f"{where}.create")
        if create < 0:
            raise ConfigError(f"{where}.create", f"negative time {create}")
        deadline = _int(_field(task, "deadline", where), f"{where}.deadline")
        if deadline < 0:
            raise ConfigError(f"{where}.deadline", f"negative time {deadline}")
        if deadline < create:
            raise ConfigError(f"{where}.deadline", f"{deadline} is before create {create}")
        ability = _int(task.get("ability", 0), f"{where}.ability")
        if ability < 0 or ability > top:
            raise ConfigError(
                f"{where}.ability", f"no agent has ability {ability} (highest is {top})"
            )
        rows.append((create, tid, start, end, deadline, ability))
    rows.sort(key=lambda r: (r[0], r[1]))  # queue order: creation, then id
    return Instance(
        width=width,
        height=height,
        agent_pos=np.asarray(pos, dtype=np.int64).reshape(-1, 2),
        agent_ability=np.asarray(abil, dtype=np.int64),
        task_id=np.asarray([r[1] for r in rows], dtype=np.int64),
        task_start=np.asarray([r[2] for r in rows], dtype=np.int64).reshape(-1, 2),
        task_end=np.asarray([r[3] for r in rows], dtype=np.int64).reshape(-1, 2),
        task_create=np.asarray([r[0] for r in rows], dtype=np.int64),
        task_deadline=np.asarray([r[4] for r in rows], dtype=np.int64),
        task_ability=np.asarray([r[5] for r in rows], dtype=np.int64),
        name=name,
    )


def _node(value: Any, where: str, floor: Floor) -> int:
    """A node given by station name or node id (a station name wins where both match)."""
    if not isinstance(value, str) or not value:
        raise ConfigError(
            where, f"expected a station name or node id, got {json.dumps(value)[:80]}"
        )
    layout = floor.layout
    if value in layout.stations:
        return layout.stations[value]
    if value in layout.index:
        return layout.index[value]
    raise ConfigError(where, f"no station or node {value!r} on layout {floor.map_id!r}")


def _layout_scenario(data: Mapping[str, Any], name: str) -> Instance:
    """SPEC §10's scenario form: ``{"layout": …, "speed": v, "agents": [{"node", "ability"}],
    "tasks": [{"id", "start", "end", …}]}`` with nodes by station name or node id."""
    spec = data["layout"]
    if not isinstance(spec, str) or not spec:
        raise ConfigError("layout", f"expected a layout name or file, got {json.dumps(spec)[:80]}")
    speed = data.get("speed", 1.0)
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not speed > 0:
        raise ConfigError("speed", f"must be a positive number of m/s, got {json.dumps(speed)}")
    if spec.startswith("grid:"):
        raise ConfigError("layout", 'a grid scenario gives "grid": [W, H] and cells [x, y]')
    try:
        floor = floor_of(spec, float(speed))
    except LayoutError as exc:
        raise ConfigError(f"layout: {exc.field}", exc.reason) from None
    agents = _field(data, "agents", "scenario")
    if not isinstance(agents, Sequence) or isinstance(agents, str) or not agents:
        raise ConfigError("agents", "expected a non-empty list")
    pos, abil = [], []
    for j, agent in enumerate(agents):
        where = f"agents[{j}]"
        if not isinstance(agent, Mapping):
            raise ConfigError(where, "expected an object with node and ability")
        pos.append(_node(_field(agent, "node", where), f"{where}.node", floor))
        a = _int(_field(agent, "ability", where), f"{where}.ability")
        if a not in (0, 1, 2):
            raise ConfigError(f"{where}.ability", f"must be 0, 1 or 2, got {a}")
        abil.append(a)
    tasks = _field(data, "tasks", "scenario")
    if not isinstance(tasks, Sequence) or isinstance(tasks, str) or not tasks:
        raise ConfigError("tasks", "expected a non-empty list")
    top = max(abil)
    seen: dict[int, int] = {}
    rows = []
    travel = floor.travel
    for i, task in enumerate(tasks):
        where = f"tasks[{i}]"
        if not isinstance(task, Mapping):
            raise ConfigError(where, "expected an object")
        tid = _int(_field(task, "id", where), f"{where}.id")
        if tid in seen:
            raise ConfigError(f"{where}.id", f"duplicate id {tid} (also tasks[{seen[tid]}])")
        seen[tid] = i
        start = _node(_field(task, "start", where), f"{where}.start", floor)
        end = _node(_field(task, "end", where), f"{where}.end", floor)
        if start == end:
            raise ConfigError(f"{where}.end", f"equals start {task['start']!r}")
        for key, node, allowed, kinds in (
            ("start", start, floor.starts, "a pickup"),
            ("end", end, floor.ends, "a drop"),
        ):
            if not np.isin(node, allowed):
                raise ConfigError(
                    f"{where}.{key}", f"{task[key]!r} is not {kinds} (or both) station"
                )
        if travel[start, end] >= UNREACHABLE:
            raise ConfigError(f"{where}.end", f"no route leads from {task['start']!r} to it")
        for j, p in enumerate(pos):
            if travel[p, start] >= UNREACHABLE:
                raise ConfigError(
                    f"{where}.start", f"agents[{j}] has no route to {task['start']!r}"
                )
        create = _int(_field(task, "create", where), f"{where}.create")
        if create < 0:
            raise ConfigError(f"{where}.create", f"negative time {create}")
        deadline = _int(_field(task, "deadline", where), f"{where}.deadline")
        if deadline < create:
            raise ConfigError(f"{where}.deadline", f"{deadline} is before create {create}")
        ability = _int(task.get("ability", 0), f"{where}.ability")
        if ability < 0 or ability > top:
            raise ConfigError(
                f"{where}.ability", f"no agent has ability {ability} (highest is {top})"
            )
        rows.append((create, tid, start, end, deadline, ability))
    ends = sorted({r[3] for r in rows})
    starts = sorted({r[2] for r in rows})
    for e in ends:  # a robot that delivered there must reach every other task's start
        if (travel[e, starts] >= UNREACHABLE).any():
            raise ConfigError("tasks", f"no route from end {floor.layout.nodes[e].id!r} to a start")
    rows.sort(key=lambda r: (r[0], r[1]))
    return Instance(
        width=0,
        height=0,
        agent_pos=np.asarray(pos, dtype=np.int64).reshape(-1, 1),
        agent_ability=np.asarray(abil, dtype=np.int64),
        task_id=np.asarray([r[1] for r in rows], dtype=np.int64),
        task_start=np.asarray([r[2] for r in rows], dtype=np.int64).reshape(-1, 1),
        task_end=np.asarray([r[3] for r in rows], dtype=np.int64).reshape(-1, 1),
        task_create=np.asarray([r[0] for r in rows], dtype=np.int64),
        task_deadline=np.asarray([r[4] for r in rows], dtype=np.int64),
        task_ability=np.asarray([r[5] for r in rows], dtype=np.int64),
        name=name,
        floor=floor,
    )


def load_scenario(path: str | Path) -> Instance:
    """Read and validate a scenario JSON file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), f"not UTF-8 text (byte {exc.start})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            str(p), f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    except RecursionError:
        raise ConfigError(str(p), "invalid JSON: nested too deeply") from None
    try:
        return instance_from_scenario(data, name=p.name)
    except ConfigError as exc:
        raise ConfigError(f"{p.name}: {exc.field}", exc.reason) from None


def scenario_config(
    inst: Instance, lookahead: int, queue: int, max_steps: int | None = None
) -> EnvConfig:
    """An ``EnvConfig`` matching a scenario's sizes (for horizons and names)."""
    if inst.floor is not None:
        return EnvConfig(
            layout=inst.floor.source,
            speed=inst.floor.speed,
            num_agents=inst.num_agents,
            num_tasks=inst.num_tasks,
            lookahead=lookahead,
            queue=queue,
            abilities=tuple(int(a) for a in inst.agent_ability),
            max_steps=max_steps,
            name=inst.name,
        )
    return EnvConfig(
        width=inst.width,
        height=inst.height,
        num_agents=inst.num_agents,
        num_tasks=inst.num_tasks,
        lookahead=lookahead,
        queue=queue,
        abilities=tuple(int(a) for a in inst.agent_ability),
        max_steps=max_steps,
        name=inst.name,
    )
