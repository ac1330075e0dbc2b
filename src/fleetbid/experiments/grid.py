"""The grid of a sweep (SPEC §7) and its plan: which runs, with which configuration, where.

The runs of a grid are the product of its values in the order A, M, K, N; each run's
configuration is the preset with the grid's values, the sweep's seeds and episodes and the
``--set`` overrides (:meth:`Plan.configs`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError
from fleetbid.contracts.runs import GRID_KEYS, RUNS_DIR
from fleetbid.learn.config import DQNConfig, make_config

#: Fields of the run configuration the grid and the sweep's own flags set (not ``--set``).
PLANNED_FIELDS = frozenset({*GRID_KEYS, "preset", "seeds", "episodes"})


# --------------------------------------------------------------------------- the grid


@dataclasses.dataclass(frozen=True)
class Grid:
    """The values of each grid key; the runs are their product, in the order A, M, K, N."""

    agents: tuple[int, ...]
    tasks: tuple[int, ...]
    lookahead: tuple[int, ...]
    queue: tuple[int, ...]

    def runs(self) -> list[RunSpec]:
        return [
            RunSpec(a, m, k, n)
            for a in self.agents
            for m in self.tasks
            for k in self.lookahead
            for n in self.queue
        ]

    def to_json(self) -> dict[str, list[int]]:
        return {key: list(getattr(self, key)) for key in GRID_KEYS}


@dataclasses.dataclass(frozen=True)
class RunSpec:
    agents: int
    tasks: int
    lookahead: int
    queue: int

    @property
    def name(self) -> str:
        """The report's run name, ``{A}A{M}T_K{K}_N{N}`` (SPEC §7)."""
        return f"{self.agents}A{self.tasks}T_K{self.lookahead}_N{self.queue}"


#: The report's grid: A ∈ {4, 10, 20} × M ∈ {20, 1000} × K ∈ {1, 5, 10, 20} × N ∈ {0 … 4}.
REPORT_GRID = Grid(
    agents=(4, 10, 20), tasks=(20, 1000), lookahead=(1, 5, 10, 20), queue=(0, 1, 2, 3, 4)
)
#: Without ``--grid``: ``fleetbid train``'s defaults, one run (list flags replace keys).
DEFAULT_GRID = Grid(agents=(4,), tasks=(20,), lookahead=(5,), queue=(0,))


def _int_values(where: str, key: str, value: Any) -> tuple[int, ...]:
    items = value if isinstance(value, list) else [value]
    out = []
    for item in items:
        if isinstance(item, bool) or not isinstance(item, int):
            raise ConfigError(
                where, f"{key}: expected an integer or a list of integers, got {value!r}"
            )
        out.append(item)
    if not out:
        raise ConfigError(where, f"empty grid: {key} has no values")
    if len(set(out)) != len(out):
        raise ConfigError(where, f"{key}: a value is listed twice in {out}")
    return tuple(out)


def grid_from_mapping(data: Any, where: str) -> Grid:
    """A grid from ``{"agents": [4, 10], "tasks": 20, …}``; missing keys keep the defaults."""
    if not isinstance(data, dict) or not data:
        raise ConfigError(
            where, "empty grid: expected a mapping of agents, tasks, lookahead, queue"
        )
    unknown = sorted(str(k) for k in data if k not in GRID_KEYS)
    if unknown:
        raise ConfigError(where, f"unknown grid key {unknown[0]!r} (known: {', '.join(GRID_KEYS)})")
    values = {k: _int_values(where, k, v) for k, v in data.items()}
    return dataclasses.replace(DEFAULT_GRID, **values)


def load_grid(text: str) -> Grid:
    """``report`` or a YAML/JSON grid file (``--grid``)."""
    if text == "report":
        return REPORT_GRID
    path = Path(text)
    if path.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise ConfigError("--grid", f"expected 'report' or a .yaml/.json file, got {text!r}")
    try:
        raw = path.read_text()
    except FileNotFoundError:
        raise ConfigError("--grid", f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError("--grid", f"{path}: cannot be read ({exc})") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw)
        else:
            import yaml

            data = yaml.safe_load(raw)
    except Exception as exc:  # yaml.YAMLError, json.JSONDecodeError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(
            "--grid", f"{path}: not valid {path.suffix[1:].upper()} ({first})"
        ) from None
    return grid_from_mapping(data, f"--grid {path}")


def parse_list(flag: str, text: str) -> tuple[int, ...]:
    """``"4,10"`` → ``(4, 10)`` for a list flag such as ``--agents``."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(flag, f"expected a comma list of integers, got {text!r}") from None
    return _int_values(flag, flag.lstrip("-"), values)


def make_grid(grid: str | None, lists: dict[str, str | None]) -> Grid:
    """``--grid`` (or the default single run) with the list flags replacing its keys."""
    base = DEFAULT_GRID if grid is None else load_grid(grid)
    values = {k: parse_list(f"--{k}", v) for k, v in lists.items() if v is not None}
    return dataclasses.replace(base, **values)


@dataclasses.dataclass(frozen=True)
class Plan:
    """One sweep: the grid's runs and the settings every run shares."""

    grid: Grid
    preset: str
    seeds: tuple[int, ...]
    episodes: int | None  # None: the preset's (report: 1000 for 20 tasks, 50 for 1000)
    overrides: dict[str, Any]  # further DQNConfig fields (``--set``)
    out: Path
    grid_source: str = "flags"
    merge: bool = True  # runs that differ only in N train in one program

    def configs(self) -> list[tuple[RunSpec, DQNConfig]]:
        """Each run's :class:`~fleetbid.learn.config.DQNConfig` (bad values: ``ConfigError``)."""
        planned = sorted(PLANNED_FIELDS & set(self.overrides))
        if planned:
            raise ConfigError("--set", f"{planned[0]} is set by the sweep's own flags, not --set")
        out = []
        for spec in self.grid.runs():
            # One seed: the trainer's greedy validation would pick nothing (it chooses the
            # exported seed) and `fleetbid report` evaluates on held-out episodes itself; for
            # the 1000-task runs it took longer than the training. `--set val_episodes=N`.
            values = {
                **({"val_episodes": 0} if len(self.seeds) == 1 else {}),
                **self.overrides,
                "episodes": self.episodes,
                "seeds": self.seeds,
            }
            values.update(dataclasses.asdict(spec))
            try:
                cfg = make_config(self.preset, **values)
            except ConfigError as exc:
                raise ConfigError(f"run {spec.name}", f"{exc.field}: {exc.reason}") from None
            out.append((spec, cfg))
        return out

    def run_dir(self, spec: RunSpec) -> Path:
        return self.out / RUNS_DIR / spec.name
