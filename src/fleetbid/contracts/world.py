"""The map the service dispatches on: grid size, cell size and named stations (stations → cells).

A map file is JSON::

    {"name": "report-10x10", "grid": [10, 10], "cell_size": 1.0,
     "stations": {"dock": [0, 0], "outbound": [9, 9]}}

The default map (``maps/default.json`` in the package) is the report's 10 × 10 grid.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from fleetbid.contracts.errors import ConfigError

Cell = tuple[int, int]


@dataclass(frozen=True)
class WorldMap:
    """Grid, cell size in metres and named stations."""

    width: int = 10
    height: int = 10
    cell_size: float = 1.0
    stations: dict[str, Cell] = field(default_factory=dict)
    name: str = "map"

    @property
    def grid(self) -> Cell:
        return (self.width, self.height)

    def on_grid(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.width and 0 <= cell[1] < self.height

    def resolve(self, where: Any) -> tuple[Cell, str | None]:
        """A cell ``[x, y]`` or a station name → ``(cell, station)``, else ``ValueError``."""
        if isinstance(where, str):
            if where not in self.stations:
                known = ", ".join(sorted(self.stations)) or "none"
                raise ValueError(f"unknown station {where!r} (known: {known})")
            return self.stations[where], where
        if (
            isinstance(where, list | tuple)
            and len(where) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in where)
        ):
            cell = (int(where[0]), int(where[1]))
            if not self.on_grid(cell):
                raise ValueError(
                    f"cell [{cell[0]}, {cell[1]}] is outside the {self.width} x {self.height} grid"
                )
            return cell, None
        raise ValueError(f"expected a cell [x, y] or a station name, got {json.dumps(where)}")

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "grid": [self.width, self.height],
            "cell_size": self.cell_size,
            "stations": {k: list(v) for k, v in self.stations.items()},
        }


def _int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(where, f"expected an integer, got {json.dumps(value)}")
    return value


def parse_map(data: Any, name: str = "map") -> WorldMap:
    """Validate a parsed map file; ``ConfigError`` names the field."""
    if not isinstance(data, dict):
        raise ConfigError("map", "expected a JSON object with grid and stations")
    grid = data.get("grid", [10, 10])
    if not isinstance(grid, list) or len(grid) != 2:
        raise ConfigError("map.grid", f"expected [W, H], got {json.dumps(grid)}")
    width, height = _int(grid[0], "map.grid[0]"), _int(grid[1], "map.grid[1]")
    if width < 1 or height < 1 or width * height < 2:
        raise ConfigError(
            "map.grid", f"needs W, H >= 1 and at least 2 cells, got [{width}, {height}]"
        )
    cell_size = data.get("cell_size", 1.0)
    if isinstance(cell_size, bool) or not isinstance(cell_size, int | float) or cell_size <= 0:
        raise ConfigError(
            "map.cell_size", f"expected a positive number, got {json.dumps(cell_size)}"
        )
    raw = data.get("stations", {})
    if not isinstance(raw, dict):
        raise ConfigError("map.stations", "expected an object name -> [x, y]")
    world = WorldMap(width, height, float(cell_size), {}, str(data.get("name", name)))
    stations: dict[str, Cell] = {}
    for key, value in raw.items():
        try:
            cell, _ = world.resolve(value if not isinstance(value, str) else None)
        except ValueError as exc:
            raise ConfigError(f"map.stations.{key}", str(exc)) from None
        stations[str(key)] = cell
    return WorldMap(width, height, float(cell_size), stations, world.name)


def load_map(path: Path | None) -> WorldMap:
    """The map in ``path``, or the packaged default (the report's 10 × 10 grid)."""
    if path is None:
        text = resources.files("fleetbid.contracts").joinpath("maps/default.json").read_text()
        return parse_map(json.loads(text), "default")
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ConfigError("--map", f"cannot read {path} ({exc.strerror or exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            "--map", f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}"
        ) from None
    return parse_map(data, Path(path).stem)
