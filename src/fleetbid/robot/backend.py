"""Motion backends: the narrow interface between the Driver and a robot's transport.

A backend is four calls (Open-RMF's boundary)::

    navigate(target)  start moving to a cell (returns at once; a new call replaces the goal)
    stop()            stop where the robot is
    position()        where the robot is, in cells (floats while moving)
    battery()         state of charge, 0 … 1

The Driver polls ``position()`` to see arrival. To plug in a real robot, wrap its navigation
stack (a ROS 2 Nav2 action client, a VDA 5050 master, a vendor SDK) in these four calls,
converting cells to map coordinates with the map's cell size.

:class:`SimBackend` ships: a robot on the grid at a constant speed, moving first along x,
then along y (SPEC §3, report Fig. 7).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

TURTLEBOT3_SPEED = 0.26  # m/s
TURTLEBOT3_RUNTIME_S = 2 * 3600.0  # the report: about 2 hours on a charge

Point = tuple[float, float]


class MotionBackend(Protocol):
    def navigate(self, target: tuple[int, int]) -> None: ...

    def stop(self) -> None: ...

    def position(self) -> Point: ...

    def battery(self) -> float: ...


class SimBackend:
    """A simulated robot: constant ``speed`` [m/s] over cells of ``cell_size`` [m], x then y."""

    def __init__(
        self,
        start: Point,
        speed: float = TURTLEBOT3_SPEED,
        cell_size: float = 1.0,
        runtime_s: float = TURTLEBOT3_RUNTIME_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if speed <= 0:
            raise ValueError("speed must be > 0")
        if cell_size <= 0:
            raise ValueError("cell_size must be > 0")
        self.cells_per_s = speed / cell_size
        self.runtime_s = runtime_s
        self._clock = clock
        self._pos: Point = (float(start[0]), float(start[1]))
        self._path: list[Point] = []
        self._since = clock()
        self._moved_s = 0.0

    def _advance(self) -> None:
        now = self._clock()
        budget = (now - self._since) * self.cells_per_s
        self._since = now
        moving = 0.0
        x, y = self._pos
        while self._path and budget > 0:
            tx, ty = self._path[0]
            d = abs(tx - x) + abs(ty - y)
            step = min(budget, d)
            if d > 0:
                x += (tx - x) * step / d
                y += (ty - y) * step / d
            budget -= step
            moving += step
            if step >= d:
                x, y = tx, ty
                self._path.pop(0)
        self._pos = (x, y)
        self._moved_s += moving / self.cells_per_s

    def navigate(self, target: tuple[int, int]) -> None:
        self._advance()
        x, y = self._pos
        tx, ty = float(target[0]), float(target[1])
        self._path = [p for p in ((tx, y), (tx, ty)) if p != (x, y)]

    def stop(self) -> None:
        self._advance()
        self._path = []

    def position(self) -> Point:
        self._advance()
        return self._pos

    def battery(self) -> float:
        self._advance()
        return max(0.0, 1.0 - self._moved_s / self.runtime_s)


def arrived(position: Point, target: tuple[int, int], tolerance: float = 1e-6) -> bool:
    return abs(position[0] - target[0]) + abs(position[1] - target[1]) <= tolerance
