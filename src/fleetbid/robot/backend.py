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
then along y (SPEC §3, report Fig. 7); :class:`LayoutSimBackend` the same robot on a floor
layout, driving its routes node by node (SPEC §10).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from fleetbid.core.floor import Floor

TURTLEBOT3_SPEED = 0.26  # m/s
TURTLEBOT3_RUNTIME_S = 2 * 3600.0  # the report: about 2 hours on a charge

Point = tuple[float, float]


class MotionBackend(Protocol):
    def navigate(self, target: Any) -> None: ...  # a cell (a node id on a layout)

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


class LayoutSimBackend:
    """A simulated robot on a floor layout (SPEC §10): it drives the floor's quickest route to
    a target node, node by node, each edge in its steps of the floor (:attr:`Floor.hop_steps`;
    one step is the time for 1 m at ``speed``, slower on an edge with a lower ``max_speed``).

    The same four calls as :class:`SimBackend`, with a node id for ``navigate``; ``position()``
    is in metres, interpolated along the edge it drives. It never turns on an edge: a new goal,
    or ``stop()``, takes effect at the end of the edge it is on (``stop()`` freezes it where it
    is; the next ``navigate`` drives that edge to its end first). :meth:`place` says where it
    is on the graph: ``(node, next node or None, share of that edge behind it)``."""

    def __init__(
        self,
        floor: Floor,
        start: int | str,
        speed: float = TURTLEBOT3_SPEED,
        runtime_s: float = TURTLEBOT3_RUNTIME_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if speed <= 0:
            raise ValueError("speed must be > 0")
        self.floor = floor
        # one step of the floor: 1 m at its clock's speed (a floor of the fleet's clock), else
        # at this robot's speed
        self.step_s = 1.0 / (floor.step_speed or speed)
        self.runtime_s = runtime_s
        self._clock = clock
        self._node = floor.node(start)
        self._next: int | None = None
        self._edge_s = 0.0  # the duration of the edge being driven
        self._done_s = 0.0  # and the time spent on it
        self._target: int | None = None
        self._moving = False
        self._since = clock()
        self._moved_s = 0.0
        self.metres = 0.0  # odometer

    def _edge_length(self, a: int, b: int) -> float:
        xy = self.floor.layout.xy
        return float(np.hypot(*(xy[b] - xy[a])))

    def _advance(self) -> None:
        now = self._clock()
        budget = now - self._since
        self._since = now
        if not self._moving:
            return
        while True:  # a robot at a node with a goal beyond it is on the next edge already
            if self._next is None:
                target = self._target
                if target is None or target == self._node:
                    break
                nxt = int(self.floor.next_hop[self._node, target])
                if nxt == self._node:  # no route leads there: stand
                    self._target = None
                    break
                self._next = nxt
                self._edge_s = max(int(self.floor.hop_steps[self._node, target]), 1) * self.step_s
                self._done_s = 0.0
            if budget <= 0:
                break
            step = min(budget, self._edge_s - self._done_s)
            self._done_s += step
            budget -= step
            self._moved_s += step
            self.metres += self._edge_length(self._node, self._next) * step / self._edge_s
            if self._done_s >= self._edge_s - 1e-12:
                self._node, self._next = self._next, None
                self._done_s = self._edge_s = 0.0
                if self._target is None:
                    break

    def navigate(self, target: int | str) -> None:
        self._advance()
        self._target = self.floor.node(target)
        self._moving = True

    def stop(self) -> None:
        self._advance()
        self._target = None
        self._moving = False

    def at(self, node: int | str) -> bool:
        """Standing at ``node``?"""
        self._advance()
        return self._next is None and self._node == self.floor.node(node)

    def place(self) -> tuple[str, str | None, float | None]:
        self._advance()
        ids = self.floor.layout.nodes
        if self._next is None:
            return ids[self._node].id, None, None
        share = min(max(self._done_s / self._edge_s, 0.0), 1.0) if self._edge_s else 0.0
        return ids[self._node].id, ids[self._next].id, share

    def node_index(self) -> int:
        """The node it stands at, or the node it drives to (its next stop)."""
        self._advance()
        return self._node if self._next is None else self._next

    def position(self) -> Point:
        self._advance()
        xy = self.floor.layout.xy
        a = xy[self._node]
        if self._next is None or not self._edge_s:
            return (float(a[0]), float(a[1]))
        b = xy[self._next]
        f = self._done_s / self._edge_s
        return (float(a[0] + (b[0] - a[0]) * f), float(a[1] + (b[1] - a[1]) * f))

    def battery(self) -> float:
        self._advance()
        return max(0.0, 1.0 - self._moved_s / self.runtime_s)
