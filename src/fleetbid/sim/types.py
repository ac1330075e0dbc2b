"""Static configuration and episode instances of the simulator (SPEC §2).

``EnvConfig`` holds what does not change during an episode (sizes, K, N, generator
parameters); ``Instance`` is one fully determined episode: the grid, the agents' initial
positions and abilities, and every task with its release time and deadline. Instances come
from :mod:`fleetbid.sim.generator` (seeded) or from a scenario file.

Two worlds (SPEC §10): the report's empty grid (``layout`` None or ``grid:WxH``: positions are
cells ``(…, 2)``, distance is Manhattan) and a floor layout (positions are node indices
``(…, 1)`` and distance is the travel time of :class:`~fleetbid.core.floor.Floor`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace

import numpy as np

from fleetbid.contracts.arrays import IntArray
from fleetbid.contracts.errors import ConfigError
from fleetbid.core.floor import Floor, floor_of
from fleetbid.core.layout import UNREACHABLE

_GRID = re.compile(r"grid:(\d+)x(\d+)")


def mean_manhattan(width: int, height: int) -> float:
    """E[d(p, q)] for two independent uniform random cells of a W x H grid."""
    return (width * width - 1) / (3 * width) + (height * height - 1) / (3 * height)


def mean_service_steps(width: int, height: int) -> float:
    """``s̄ = 2 E[d]``: mean empty leg plus mean loaded leg (≈ 13.2 on 10 x 10)."""
    return 2.0 * mean_manhattan(width, height)


def floor_service_steps(floor: Floor) -> float:
    """``s̄`` on a layout: the mean loaded leg ``d(start, end)`` over (start, end) station
    pairs plus the mean empty leg ``d(end, start)`` from a drop to the next pickup (pairs of
    distinct nodes; SPEC §2's ``2 E[d]`` where starts and ends are every cell)."""
    out = 0.0
    for a, b in ((floor.starts, floor.ends), (floor.ends, floor.starts)):
        d = floor.travel[np.ix_(a, b)].astype(np.float64)
        keep = (a[:, None] != b[None, :]) & (d < UNREACHABLE)
        out += float(d[keep].mean()) if keep.any() else 0.0
    return out


@dataclass(frozen=True)
class EnvConfig:
    """Everything that fixes a family of episodes. Defaults are the report's 4A20T_K5_N0."""

    width: int = 10
    height: int = 10
    num_agents: int = 4
    num_tasks: int = 20
    lookahead: int = 5  # K
    queue: int = 0  # N
    abilities: tuple[int, ...] | str | None = None  # None: j mod 3; "random"; or explicit
    initial_tasks: int | None = None  # None: min(M, A)
    load: float = 0.8
    arrival_rate: float | None = None  # overrides load when given
    slack_min: int = 15
    slack_max: int = 35
    max_steps: int | None = None  # None: 100 + 4 ceil(M s̄ / A)
    name: str | None = field(default=None, compare=False)
    layout: str | None = None  # a layout name or file (SPEC §10); None: the W x H grid
    speed: float = 1.0  # robot speed [m/s] on a layout (edges' max_speed may slow it)
    traffic: bool = False  # SPEC §10 traffic on: one robot per node and edge, PIBT moves

    def __post_init__(self) -> None:
        if not isinstance(self.traffic, bool):
            raise ConfigError("traffic", f"expected true or false, got {self.traffic!r}")
        if self.traffic and self.layout is None:  # the grid as a layout: traffic needs its graph
            object.__setattr__(self, "layout", f"grid:{self.width}x{self.height}")
        if self.layout is not None:
            if not isinstance(self.layout, str) or not self.layout:
                raise ConfigError("layout", f"expected a layout name or file, got {self.layout!r}")
            m = _GRID.fullmatch(self.layout)
            if m is not None:  # grid:WxH is the report's world itself, bit for bit
                object.__setattr__(self, "width", int(m.group(1)))
                object.__setattr__(self, "height", int(m.group(2)))
                if not self.traffic:
                    object.__setattr__(self, "layout", None)
        if isinstance(self.speed, bool) or not isinstance(self.speed, (int, float)):
            raise ConfigError("speed", f"must be a number of m/s, got {self.speed!r}")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ConfigError("speed", f"must be > 0 m/s, got {self.speed}")
        checks: list[tuple[str, bool, str]] = [
            ("grid", self.width >= 1 and self.height >= 1, "width and height must be >= 1"),
            ("grid", self.width * self.height >= 2, "needs at least 2 cells"),
            ("agents", self.num_agents >= 1, f"must be >= 1, got {self.num_agents}"),
            ("tasks", self.num_tasks >= 1, f"must be >= 1, got {self.num_tasks}"),
            ("lookahead", self.lookahead >= 1, f"K must be >= 1, got {self.lookahead}"),
            ("queue", self.queue >= 0, f"N must be >= 0, got {self.queue}"),
            ("load", self.load > 0, f"must be > 0, got {self.load}"),
            ("slack_min", self.slack_min >= 0, f"must be >= 0, got {self.slack_min}"),
            (
                "slack_max",
                self.slack_max >= self.slack_min,
                f"must be >= slack_min ({self.slack_min}), got {self.slack_max}",
            ),
        ]
        if self.arrival_rate is not None:
            checks.append(
                ("arrival_rate", self.arrival_rate > 0, f"must be > 0, got {self.arrival_rate}")
            )
        if self.initial_tasks is not None:
            checks.append(
                (
                    "initial_tasks",
                    0 <= self.initial_tasks <= self.num_tasks,
                    f"must lie in 0..{self.num_tasks}, got {self.initial_tasks}",
                )
            )
        if self.max_steps is not None:
            checks.append(("max_steps", self.max_steps >= 1, f"must be >= 1, got {self.max_steps}"))
        for name, ok, reason in checks:
            if not ok:
                raise ConfigError(name, reason)
        if isinstance(self.abilities, str):
            if self.abilities != "random":
                raise ConfigError(
                    "abilities", f"expected a list or 'random', got {self.abilities!r}"
                )
        elif self.abilities is not None:
            if len(self.abilities) != self.num_agents:
                raise ConfigError(
                    "abilities",
                    f"expected {self.num_agents} levels (one per agent), got {len(self.abilities)}",
                )
            bad = [a for a in self.abilities if a not in (0, 1, 2)]
            if bad:
                raise ConfigError("abilities", f"levels must be 0, 1 or 2, got {bad[0]}")

    @property
    def grid(self) -> tuple[int, int]:
        return (self.width, self.height)

    @property
    def floor(self) -> Floor | None:
        """The layout's tables (cached per name and speed); None on the report's grid."""
        if self.layout is None:
            return None
        return floor_of(self.layout, self.speed)

    @property
    def service_steps(self) -> float:
        floor = self.floor
        if floor is not None:
            return floor_service_steps(floor)
        return mean_service_steps(self.width, self.height)

    @property
    def rate(self) -> float:
        """Poisson arrivals per step after t = 0."""
        if self.arrival_rate is not None:
            return self.arrival_rate
        return self.load * self.num_agents / self.service_steps

    @property
    def n_initial(self) -> int:
        if self.initial_tasks is not None:
            return self.initial_tasks
        return min(self.num_tasks, self.num_agents)

    @property
    def horizon(self) -> int:
        """``max_steps``: the truncation step."""
        if self.max_steps is not None:
            return self.max_steps
        return 100 + 4 * math.ceil(self.num_tasks * self.service_steps / self.num_agents)

    @property
    def run_name(self) -> str:
        """SPEC §7 name, e.g. ``4A20T_K5_N0``."""
        if self.name:
            return self.name
        name = f"{self.num_agents}A{self.num_tasks}T_K{self.lookahead}_N{self.queue}"
        if self.traffic:
            name += "_traffic"
        floor = self.floor
        return name if floor is None else f"{floor.map_id}_{name}"

    def with_(self, **changes: object) -> EnvConfig:
        return replace(self, **changes)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Instance:
    """One fully determined episode. Tasks are stored in queue order (create, then id).

    On a layout (``floor`` given) positions are node indices ``(…, 1)`` and ``width``,
    ``height`` are 0."""

    width: int
    height: int
    agent_pos: IntArray  # (A, 2) initial cells; (A, 1) nodes on a layout
    agent_ability: IntArray  # (A,)
    task_id: IntArray  # (M,) external ids
    task_start: IntArray  # (M, 2); (M, 1) on a layout
    task_end: IntArray  # (M, 2); (M, 1) on a layout
    task_create: IntArray  # (M,)
    task_deadline: IntArray  # (M,)
    task_ability: IntArray  # (M,)
    name: str = "instance"
    floor: Floor | None = field(default=None, compare=False, repr=False)

    @property
    def num_agents(self) -> int:
        return int(self.agent_pos.shape[0])

    @property
    def num_tasks(self) -> int:
        return int(self.task_start.shape[0])

    @property
    def grid(self) -> tuple[int, int]:
        return (self.width, self.height)

    def task_lengths(self) -> IntArray:
        """``(M,)`` ``d(start, end)`` of every task (Manhattan, or travel time on a layout)."""
        if self.floor is not None:
            return self.floor.distance(self.task_start, self.task_end).astype(np.int64)
        return np.abs(self.task_start - self.task_end).sum(axis=-1)

    def to_scenario(self) -> dict[str, object]:
        """The scenario-file form of SPEC §2 (JSON-ready); on a layout, SPEC §10's form with
        ``layout`` and node ids."""
        if self.floor is not None:
            nodes = self.floor.layout.nodes
            return {
                "layout": self.floor.source,
                "speed": self.floor.speed,
                "agents": [
                    {"node": nodes[int(p[0])].id, "ability": int(a)}
                    for p, a in zip(self.agent_pos, self.agent_ability, strict=True)
                ],
                "tasks": [
                    {
                        "id": int(self.task_id[i]),
                        "start": nodes[int(self.task_start[i, 0])].id,
                        "end": nodes[int(self.task_end[i, 0])].id,
                        "create": int(self.task_create[i]),
                        "deadline": int(self.task_deadline[i]),
                        "ability": int(self.task_ability[i]),
                    }
                    for i in range(self.num_tasks)
                ],
            }
        return {
            "grid": [self.width, self.height],
            "agents": [
                {"pos": [int(p[0]), int(p[1])], "ability": int(a)}
                for p, a in zip(self.agent_pos, self.agent_ability, strict=True)
            ],
            "tasks": [
                {
                    "id": int(self.task_id[i]),
                    "start": [int(self.task_start[i, 0]), int(self.task_start[i, 1])],
                    "end": [int(self.task_end[i, 0]), int(self.task_end[i, 1])],
                    "create": int(self.task_create[i]),
                    "deadline": int(self.task_deadline[i]),
                    "ability": int(self.task_ability[i]),
                }
                for i in range(self.num_tasks)
            ],
        }
