"""Driver: executes the assigned tasks in order through a motion backend.

For the current task it drives to the start cell, reports ``picked_up``, drives to the end
cell and reports ``completed``, then takes the next held task. A robot already on the start
cell picks up at once (SPEC §3). Cancel drops a task (stopping if it is the current one);
pause stops the robot until resume.

On a floor layout (:meth:`Driver.use_floor`, with a :class:`~.backend.LayoutSimBackend`) the
targets are the tasks' nodes (``start_node``/``end_node``) and the backend drives the route;
a task without nodes, or with a node this robot's layout lacks, is reported ``failed``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fleetbid.contracts.protocol import TaskInfo
from fleetbid.robot.backend import LayoutSimBackend, MotionBackend, arrived


@dataclass
class Held:
    info: TaskInfo
    picked_up: bool = False


class Driver:
    def __init__(self, backend: MotionBackend, tolerance: float = 1e-6) -> None:
        self.backend = backend
        self.tolerance = tolerance
        self.tasks: list[Held] = []
        self.paused = False
        self._goal: Any = None  # a cell, or a node id on a layout
        self.failed: list[tuple[str, str]] = []  # (task, why) to report, on a layout

    @property
    def on_layout(self) -> bool:
        return isinstance(self.backend, LayoutSimBackend)

    def use_floor(self, backend: LayoutSimBackend) -> None:
        """Drive on a layout from now on, through ``backend`` (a new layout: a new backend)."""
        self.backend.stop()
        self.backend = backend
        self._goal = None

    # ------------------------------------------------------------------ commands

    def assign(self, info: TaskInfo) -> None:
        if all(h.info.id != info.id for h in self.tasks):
            self.tasks.append(Held(info, info.status == "picked_up"))

    def cancel(self, task_id: str) -> None:
        if self.tasks and self.tasks[0].info.id == task_id:
            self.backend.stop()
            self._goal = None
        self.tasks = [h for h in self.tasks if h.info.id != task_id]

    def sync(self, infos: list[TaskInfo]) -> None:
        """Hold exactly the server's list, in its order, keeping what was already done."""
        mine = {h.info.id: h for h in self.tasks}
        current = self.tasks[0].info.id if self.tasks else None
        self.tasks = [
            Held(i, i.status == "picked_up" or (i.id in mine and mine[i.id].picked_up))
            for i in infos
        ]
        if not self.tasks or self.tasks[0].info.id != current:
            self.backend.stop()
            self._goal = None

    def pause(self) -> None:
        self.paused = True
        self.backend.stop()
        self._goal = None

    def resume(self) -> None:
        self.paused = False

    # ------------------------------------------------------------------ state

    @property
    def held_ids(self) -> list[str]:
        return [h.info.id for h in self.tasks]

    @property
    def busy(self) -> bool:
        return bool(self.tasks)

    def effective_position(self) -> tuple[int, int]:
        """End cell of the last held task, or the robot's own cell (SPEC §3)."""
        if self.tasks:
            return self.tasks[-1].info.end
        x, y = self.backend.position()
        return (round(x), round(y))

    def effective_node(self) -> int:
        """On a layout: the end node of the last held task, else the node the robot stands at
        or drives to (SPEC §3's effective position as a node index)."""
        backend = self.backend
        assert isinstance(backend, LayoutSimBackend)
        index = backend.floor.layout.index
        if self.tasks and self.tasks[-1].info.end_node in index:
            return index[str(self.tasks[-1].info.end_node)]
        return backend.node_index()

    def _layout_target(self, current: Held) -> str | None:
        node = current.info.end_node if current.picked_up else current.info.start_node
        backend = self.backend
        assert isinstance(backend, LayoutSimBackend)
        return node if node is not None and node in backend.floor.layout.index else None

    # ------------------------------------------------------------------ driving

    def step(self) -> list[tuple[str, str]]:
        """Advance; returns the ``(task id, "picked_up" | "completed")`` events that happened."""
        events: list[tuple[str, str]] = []
        while self.tasks and not self.paused:
            current = self.tasks[0]
            target: Any = current.info.end if current.picked_up else current.info.start
            if self.on_layout:
                target = self._layout_target(current)
                if target is None:  # not a node of this robot's layout: it cannot drive it
                    events.append((current.info.id, "failed"))
                    self.failed.append((current.info.id, "its node is not on the robot's layout"))
                    self.tasks.pop(0)
                    continue
            if self._arrived(target):
                self._goal = None
                if not current.picked_up:
                    current.picked_up = True
                    events.append((current.info.id, "picked_up"))
                    continue
                events.append((current.info.id, "completed"))
                self.tasks.pop(0)
                continue
            if self._goal != target:
                self.backend.navigate(target)
                self._goal = target
            break
        return events

    def _arrived(self, target: Any) -> bool:
        backend = self.backend
        if isinstance(backend, LayoutSimBackend):
            return backend.at(target)
        return arrived(backend.position(), target, self.tolerance)
